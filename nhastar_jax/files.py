"""Output files written atomically, and output paths checked before any work is done.

A crash, a full disk or a bad path must never leave half a file where a good one was: every
writer here writes a temporary file in the target's directory and renames it into place.
"""
from __future__ import annotations

import contextlib
import json
import math
import os

import numpy as np

from nhastar_jax.schema import ConfigError

#: Figure formats the plotting helpers write (by file extension).
FIGURE_FORMATS = ("png", "pdf", "svg")


class OutputError(ConfigError):
    """An output path that cannot be written (a directory, under a file, unknown format...)."""


def check_output_dir(path: str, what: str = "output folder") -> str:
    """Refuse an output folder up front, naming it: it must be (or be creatable as) a writable
    directory, not a file."""
    if not path:
        raise OutputError(f"{what}: empty path")
    if os.path.exists(path) and not os.path.isdir(path):
        raise OutputError(f"{path}: {what} is a file, not a directory")
    check_output(os.path.join(path, "probe"), what)
    return path


def check_output(path: str, what: str = "output", formats: tuple | None = None,
                 allow_dir: bool = False) -> str:
    """Refuse an output path up front, naming it; returns the path.

    Checks that it is not an existing directory (unless `allow_dir`), that its parent is (or
    can be made) a writable directory, and, with `formats`, that its extension is one of them.
    """
    if not path:
        raise OutputError(f"{what}: empty path")
    if os.path.isdir(path) and not allow_dir:
        raise OutputError(f"{path}: {what} path is a directory")
    if os.path.exists(path) and not (os.path.isfile(path) or os.path.isdir(path)):
        # a device or a pipe (e.g. /dev/full): renaming a temporary file over it would replace it
        raise OutputError(f"{path}: {what} path is not a regular file")
    if formats is not None:
        ext = os.path.splitext(path)[1].lower().lstrip(".")
        if ext not in formats:
            raise OutputError(f"{path}: {what} needs one of the extensions "
                              f"{', '.join('.' + f for f in formats)}" + (f", not .{ext}" if ext else ""))
    parent = os.path.dirname(os.path.abspath(path))
    probe = parent
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise OutputError(f"{path}: cannot write {what} ({probe} is a file, not a directory)")
    if not os.access(probe, os.W_OK):
        raise OutputError(f"{path}: cannot write {what} ({probe} is not writable)")
    return path


@contextlib.contextmanager
def atomic_path(path: str, what: str = "output"):
    """Yield a temporary path beside `path` (same extension); rename it into place on success.

    On any error the temporary file is removed and `path` keeps its old content. OS errors
    become OutputError naming the file.
    """
    parent = os.path.dirname(os.path.abspath(path))
    root, ext = os.path.splitext(os.path.basename(path))
    tmp = os.path.join(parent, f".{root}.tmp{os.getpid()}{ext}")
    try:
        os.makedirs(parent, exist_ok=True)
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        raise OutputError(f"{path}: cannot write {what} ({e.strerror or e})") from e
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path: str, text: str, what: str = "output") -> None:
    with atomic_path(path, what) as tmp:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def plain_json(o):
    """Plain JSON values: NumPy scalars unwrapped, NaN and infinities as null (JSON has neither)."""
    if isinstance(o, dict):
        return {k: plain_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return plain_json(o.tolist())
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def write_json(path: str, obj, what: str = "JSON output") -> None:
    """Plain JSON (`plain_json`), atomically; a path ending in .gz is written gzip-compressed."""
    text = json.dumps(plain_json(obj), indent=1, allow_nan=False) + "\n"
    if not path.endswith(".gz"):
        write_text(path, text, what)
        return
    import gzip
    with atomic_path(path, what) as tmp:
        with open(tmp, "wb") as f:
            f.write(gzip.compress(text.encode(), compresslevel=9, mtime=0))
            f.flush()
            os.fsync(f.fileno())


def read_json(path: str, what: str = "results file"):
    """A JSON file written by `write_json` (.json or .json.gz); errors name the file."""
    from nhastar_jax import schema
    if not str(path).endswith(".gz"):
        return schema.read_json(path, schema.ConfigError, what)
    import gzip
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            return json.load(f)
    except OSError as e:
        raise schema.ConfigError(f"{path}: cannot read {what} ({getattr(e, 'strerror', None) or e})") from e
    except (json.JSONDecodeError, UnicodeDecodeError, EOFError) as e:
        raise schema.ConfigError(f"{path}: not a gzip-compressed JSON {what} ({type(e).__name__})") from e


def save_figure(fig, path: str, dpi: int = 110) -> str:
    """Save a matplotlib figure atomically in the format its extension names."""
    import matplotlib.pyplot as plt
    check_output(path, "figure", FIGURE_FORMATS)
    fmt = os.path.splitext(path)[1].lower().lstrip(".")
    try:
        fig.tight_layout()
        with atomic_path(path, "figure") as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)
    return path
