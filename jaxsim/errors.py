"""The one error type jaxsim raises for bad input (configuration, study files, result files)."""


class JaxsimError(ValueError):
    """Bad input, reported to the user as one line (the CLI exits with status 2).

    The message names the file or key, the value, and what is allowed.
    """


class ResourceFailure(JaxsimError):
    """The system refused a write (disk full, file-size limit, quota, I/O error): one line, and
    the CLI exits with status 1. A sweep's file keeps every finished cell for ``--resume``."""


class WorkerFailure(JaxsimError):
    """A worker process of a sweep died and could not be replaced, or died again running the
    same block (killed, out of memory, a crash in XLA): one line, and the CLI exits with
    status 3. The file keeps every finished cell for ``--resume``."""
