"""Durable small-file writes, one-line error text and the checkpoint step listing, shared by the checkpoint
store and the run directory.

Assumes a local POSIX file system: a rename is atomic, and an fsync of the parent directory makes it durable.
"""
from __future__ import annotations

import os
import re
import uuid
from pathlib import Path
from typing import Any

import jax
import numpy as np

_STEP_DIR = re.compile(r"^step_(\d+)$")


def step_numbers(directory: Path) -> list[int]:
    """The N of every `step_N` subdirectory of `directory` (a checkpoints/ dir), ascending; OSError if it cannot
    be listed."""
    return sorted(int(m.group(1)) for p in Path(directory).iterdir()
                  if (m := _STEP_DIR.match(p.name)) and p.is_dir())


def one_line(exc: BaseException, limit: int = 300) -> str:
    """Squash an exception (orbax errors span many lines) into one short line."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    text = f"{type(exc).__name__}: {text}"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def fsync_dir(path: Path) -> None:
    """Make a rename or a new entry in `path` durable."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return  # not every platform lets us open a directory
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str) -> None:
    """Write a file so readers see either the old or the whole new content."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex}")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fsync_dir(path.parent)


def to_jsonable(obj: Any) -> Any:
    """json.dumps default: numpy / jax scalars and arrays become Python values."""
    if isinstance(obj, (np.generic, np.ndarray, jax.Array)):
        return np.asarray(obj).tolist()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
