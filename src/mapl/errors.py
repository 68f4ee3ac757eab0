"""Errors shown to users as one clear line (the CLI catches ``MaplError`` and prints its message)."""


class MaplError(Exception):
    """A problem caused by the user's input or environment, reported without a traceback."""


class ConfigError(MaplError):
    """An invalid configuration value (unknown terrain, bad device, malformed file...)."""


def config_from_dict(cls, data, section: str):
    """``cls(**data)`` for a config dataclass, with one clear error naming unknown keys of ``section``."""
    data = dict(data or {})
    known = set(cls.__dataclass_fields__)
    unknown = set(data) - known
    if unknown:
        raise ConfigError(f"unknown {section} config keys {sorted(unknown)}; valid: {sorted(known)}")
    return cls(**data)
