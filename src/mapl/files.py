"""Files the user names: each failure to read one, or to write where asked, is one line naming the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from mapl.errors import ConfigError


def read_text(path: str | Path, what: str = "file") -> str:
    """The UTF-8 text of ``path``; ``what`` names the kind of file in the error (e.g. "config file")."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{what} {path} is not UTF-8 text (byte {exc.object[exc.start]:#04x} at {exc.start})"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{what} {path} cannot be read ({exc.strerror or exc})") from None


def read_yaml(path: str | Path, what: str = "file") -> Any:
    """The parsed YAML of ``path`` (None when it is empty)."""
    text = read_text(path, what)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what} {path} is not valid YAML ({yaml_reason(exc)})") from None


def read_json(path: str | Path, what: str = "file") -> Any:
    """The parsed JSON of ``path``."""
    text = read_text(path, what)
    try:
        return json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"{what} {path} is not valid JSON ({exc})") from None


def yaml_reason(exc: yaml.YAMLError) -> str:
    """PyYAML's several-line message as one line: where, then what."""
    mark, problem = getattr(exc, "problem_mark", None), getattr(exc, "problem", None)
    if mark is None or not problem:
        return " ".join(str(exc).split())
    return f"line {mark.line + 1}, column {mark.column + 1}: {problem}"


def check_output_file(path: str | Path, flag: str) -> Path:
    """``path`` as a file to write, refused before any work when it is a folder or a file blocks its folder."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{flag} {path} is a folder; give the file to write")
    _check_no_file_above(path.parent, path, flag)
    return path


def check_output_folder(path: str | Path, flag: str) -> Path:
    """``path`` as a folder to write into, refused before any work when a file is in its place or above it."""
    path = Path(path)
    _check_no_file_above(path, path, flag)
    return path


def _check_no_file_above(folder: Path, path: Path, flag: str) -> None:
    blocked = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), None)
    if blocked is not None:
        raise ConfigError(f"{flag} {path}: {blocked} is a file, not a folder")
