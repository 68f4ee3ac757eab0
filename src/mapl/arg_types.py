"""argparse ``type=`` functions every command shares: a bad value is refused with argparse's one-line message."""

from __future__ import annotations

import argparse
import json

from mapl.errors import ConfigError


def positive_int(text: str) -> int:
    """Counts: 0 and negatives are refused."""
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    """Counts where 0 means none."""
    return _int_at_least(text, 0)


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
    return value


def port_number(text: str) -> int:
    """A TCP port, 0 (any free one) to 65535."""
    port = non_negative_int(text)
    if port > 65535:
        raise argparse.ArgumentTypeError(f"must be <= 65535, got {port}")
    return port


def json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not JSON: {exc}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("must be a JSON object")
    return value


def key_values(items: list[str], what: str) -> dict[str, float]:
    """``NAME=NUMBER`` items (``--lambdas``, ``--rule-error-rate``) as a dict; ``what`` names the flag in errors."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not key.strip():
            raise ConfigError(f"{what} {item!r} must look like NAME=NUMBER")
    return out
