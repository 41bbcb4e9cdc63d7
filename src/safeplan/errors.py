"""Errors that users see: one line, naming the problem."""


class ConfigError(ValueError):
    """A configuration value, scenario name or field is not valid.

    Raised with a one-line message that names the field and what is allowed,
    so the CLI can print it as is.
    """
