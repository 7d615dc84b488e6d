"""File-tree snapshots for the tests that check a refused run wrote nothing."""
import os
from pathlib import Path


def tree(root: Path) -> dict[str, tuple]:
    """Every path under root with its bytes (None for a directory) and mode: what 'nothing written' compares."""
    out = {}
    for base, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(base) / name
            out[str(p.relative_to(root))] = (None if p.is_dir() else p.read_bytes(), p.stat().st_mode)
    return out
