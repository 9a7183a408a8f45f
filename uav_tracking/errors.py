"""The package's error for bad input files and values, in a module of its own (no numpy), so
that the command line can catch it without importing the science."""


class ConfigError(ValueError):
    """A scenario file problem, worded as ``FILE: KEY: what is wrong``."""
