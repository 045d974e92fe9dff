"""The package version (one place: the provenance of every file quotes it)."""

__version__ = "0.1.0"
