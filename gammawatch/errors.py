"""Errors that gammawatch raises on purpose."""


class ConfigError(ValueError):
    """A parameter or configuration file is invalid; the message says which value and why."""
