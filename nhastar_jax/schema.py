"""Strict dataclass <-> JSON: one builder for every config and file section, and content hashes.

Every config dataclass of the project is read through `build`: unknown keys, wrong types and
non-finite numbers are refused with the file and the field, then the dataclass's own
`problems()` (if it has one) names any value outside its range.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from typing import Any


class ConfigError(ValueError):
    """A config or input file is unreadable, or has unknown keys or invalid values."""


def read_json(path: str | os.PathLike, error=ConfigError, what: str = "file"):
    """json.load with errors that name the file: `error(f"{path}: ...")` on any failure."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise error(f"{path}: cannot read {what} ({e.strerror})") from e
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not a text {what} (byte {e.start} is not UTF-8)") from e
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as e:
        raise error(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from e
    except RecursionError:
        raise error(f"{path}: not valid JSON here (nested too deeply)") from None
    except _DuplicateKey as e:
        raise error(f"{path}: key '{e.args[0]}' appears twice in one object") from None


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs):
    """json's object hook: an object whose key appears twice is refused (the last would win)."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def short(v) -> str:
    """A value for an error line: its repr, cut to 60 characters."""
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _finite(v) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:          # an integer beyond float64's range
        return False


def _check_value(ref, v, where: str, key: str, error):
    """`v` converted to the type of the default `ref`, or `error` naming the field."""
    def bad(kind):
        return error(f"{where}: field '{key}' must be {kind}, got {short(v)}")
    if isinstance(ref, bool):
        if not isinstance(v, bool):
            raise bad("true or false")
        return v
    if isinstance(ref, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad("a whole number")
        return v
    if isinstance(ref, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
            raise bad("a finite number")
        return float(v)
    if isinstance(ref, str):
        if not isinstance(v, str):
            raise bad("a string")
        return v
    if isinstance(ref, tuple):
        # the element type is the default's: whole numbers, numbers or strings
        kind = type(ref[0]) if ref else int
        if kind is str:
            if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
                raise bad("a non-empty list of strings")
            return tuple(v)
        if kind is float:
            if not isinstance(v, list) or not v or any(
                    isinstance(x, bool) or not isinstance(x, (int, float)) or not _finite(x) for x in v):
                raise bad("a non-empty list of finite numbers")
            return tuple(float(x) for x in v)
        if not isinstance(v, list) or not v or any(isinstance(x, bool) or not isinstance(x, int)
                                                   for x in v):
            raise bad("a non-empty list of whole numbers")
        return tuple(v)
    if dataclasses.is_dataclass(ref):
        return build(type(ref), v, f"{where}: {key}", error)
    raise bad(type(ref).__name__)


def build(cls, d: Any, where: str, error=ConfigError):
    """Instantiate dataclass `cls` from dict `d`; missing keys keep their defaults.

    Raises:
      error: `d` is not an object, has unknown keys, a value of the wrong type or a
        non-finite number, or `cls(...).problems()` reports a value out of range.
    """
    if not isinstance(d, dict):
        raise error(f"{where}: must be an object, got {type(d).__name__}")
    d = _without_retired(cls, d, where, error)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - fields)
    if unknown:
        raise error(f"{where}: unknown keys {unknown}; known: {sorted(fields)}")
    default = cls()
    kwargs = {k: _check_value(getattr(default, k), v, where, k, error) for k, v in d.items()}
    obj = cls(**kwargs)
    check(obj, where, error)
    return obj


def _without_retired(cls, d: dict, where: str, error) -> dict:
    """`d` without the fields `cls.RETIRED` names (options that lost and were deleted) where
    they hold the value that means what the code still does; any other value is refused, so an
    old artefact loads only where it behaves as it did (docs/tried.md says how to revive one)."""
    retired = getattr(cls, "RETIRED", {})
    for k in set(d) & set(retired):
        if d[k] != retired[k] or isinstance(d[k], bool) != isinstance(retired[k], bool):
            raise error(f"{where}: field '{k}' was removed (only its old default {retired[k]!r} is "
                        f"accepted, got {d[k]!r}; docs/tried.md names the commit to revive it from)")
    return {k: v for k, v in d.items() if k not in retired}


def check(obj, where: str, error=ConfigError) -> None:
    """Raise `error` for the first range problem `obj.problems()` reports (recursively)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            check(v, f"{where}: {f.name}", error)
    for key, msg in getattr(obj, "problems", lambda: [])():
        raise error(f"{where}: field '{key}' {msg}")


def to_dict(obj) -> Any:
    """Nested dataclasses -> plain JSON values (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


def digest(*parts) -> str:
    """A short content hash of JSON-able parts (dataclasses allowed), stable across runs."""
    text = json.dumps([to_dict(p) for p in parts], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two plain-JSON trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def file_digest(*paths: str) -> str:
    """Hash of files' bytes: keys a cache to the code that produced it."""
    h = hashlib.sha256()
    for p in paths:
        with open(p, "rb") as f:
            h.update(f.read())
    return h.hexdigest()[:16]
