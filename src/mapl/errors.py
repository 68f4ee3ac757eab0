"""Errors shown to users as one clear line (the CLI catches ``MaplError`` and prints its message)."""


class MaplError(Exception):
    """A problem caused by the user's input or environment, reported without a traceback."""


class ConfigError(MaplError):
    """An invalid configuration value (unknown terrain, bad device, malformed file...)."""
