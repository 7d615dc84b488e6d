"""`state_digest`: a content hash of a pytree, stored beside every checkpoint and printed in every summary.

Two runs that end in the same state give the same digest, so it is also the project's bit-exactness check
(resumed vs uninterrupted runs, sweeps vs single runs, before vs after a refactor).
"""
from __future__ import annotations

import hashlib
import re
from typing import Any

import jax
import numpy as np

# Object reprs in a treedef (e.g. a flax TrainState's static apply_fn) carry a
# memory address that changes between processes; it must not enter the digest.
_ADDRESS_RE = re.compile(r"\s+at\s+0x[0-9a-fA-F]+")


def _leaf_to_numpy(leaf: Any) -> np.ndarray:
    """Host copy of a leaf as a C-contiguous numpy array."""
    arr = np.ascontiguousarray(np.asarray(leaf))
    if arr.dtype.hasobject:
        raise TypeError(f"state_digest: unsupported object leaf of type {type(leaf).__name__}")
    return arr


def _update_framed(h: "hashlib._Hash", data: bytes | memoryview) -> None:
    """Feed length-prefixed data so adjacent fields cannot run into each other."""
    h.update(len(data).to_bytes(8, "little"))
    h.update(data)


def state_digest(tree: Any) -> str:
    """Return a sha256 hex digest of a pytree's structure and contents.

    Covers the treedef string (with memory addresses removed) and, for every
    leaf in tree-flatten order, its dtype, shape and raw bytes. Works with jax
    arrays, numpy arrays and Python scalars; equal states give equal digests
    and changing any single element changes the digest.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h = hashlib.sha256()
    _update_framed(h, _ADDRESS_RE.sub("", str(treedef)).encode())
    for leaf in leaves:
        arr = _leaf_to_numpy(leaf)
        _update_framed(h, f"{arr.dtype.name}|{arr.dtype.str}|{arr.shape}".encode())
        # reshape(-1) makes 0-d arrays viewable as bytes without a copy.
        _update_framed(h, memoryview(arr.reshape(-1).view(np.uint8)))
    return h.hexdigest()
