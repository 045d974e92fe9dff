"""The one error type jaxsim raises for bad input (configuration, study files, result files)."""


class JaxsimError(ValueError):
    """Bad input, reported to the user as one line (the CLI exits with status 2).

    The message names the file or key, the value, and what is allowed.
    """
