"""One pytree as one Orbax checkpoint directory: `TreeCheckpointer.save(path, tree)` / `.restore(path, target)`.

Orbax's quirks are handled here and nowhere else: zero-size leaves (refused by Orbax) are left out and rebuilt
from the target; leaves restore with the target's sharding (a tree saved on a GPU restores onto the CPU); the
asyncio threads a synchronous save leaves winding down are joined; the multi-screen tracebacks of reads that a
failed restore abandons are dropped. `checkpoint.CheckpointStore` adds steps, digests, commits and retention.
"""
from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import jax
import numpy as np
import orbax.checkpoint as ocp

from mairl_jax.store.fsio import one_line

_LOG = logging.getLogger(__name__)
# save() waits at most this long for threads that orbax started and is
# already shutting down (asyncio's default executor winds down lazily).
_THREAD_JOIN_TIMEOUT_S = 10.0


class TreeReadError(RuntimeError):
    """A tree cannot be restored; the message is one line."""


def _join_new_threads(before: set[threading.Thread]) -> None:
    """Wait for asyncio worker threads started since `before` to finish.

    Orbax's synchronous save runs an event loop whose default executor
    (threads named "asyncio_N") is shut down without waiting, so its worker
    would otherwise still be alive when save() returns. Only those threads
    are joined, so an unrelated thread started meanwhile never blocks a save.
    """
    deadline = time.monotonic() + _THREAD_JOIN_TIMEOUT_S
    for thread in threading.enumerate():
        if thread in before or not thread.name.startswith("asyncio_"):
            continue
        thread.join(max(0.0, deadline - time.monotonic()))


@contextlib.contextmanager
def _quiet_abandoned_orbax_reads() -> Iterator[None]:
    """Drop the tracebacks of read coroutines a failed orbax restore abandons.

    When one array read fails, orbax leaves its sibling reads unawaited; as
    each is finalized it prints a multi-screen TensorStore dump through
    sys.unraisablehook. The failure is already reported in one line, so while
    a restore runs (and the garbage collector picks them up) those dumps, and
    only those, are dropped.
    """
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        code = getattr(unraisable.object, "cr_code", None)
        if code is not None and f"{os.sep}orbax{os.sep}" in code.co_filename:
            return
        previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def _default_sharding() -> jax.sharding.Sharding:
    """Sharding for abstract target leaves that do not name one."""
    return jax.sharding.SingleDeviceSharding(jax.devices()[0])


def _pack(tree: Any) -> dict[str, Any]:
    """Flat {leaf index: leaf} without zero-size leaves (Orbax refuses them; e.g. brax's empty `act`).

    The tree structure itself is covered by the sidecar digest, and empty leaves are rebuilt from the target.
    """
    leaves = jax.tree_util.tree_leaves(tree)
    return {str(i): leaf for i, leaf in enumerate(leaves) if np.size(leaf) > 0}


def _abstract_leaf(leaf: Any) -> Any:
    """What orbax should restore one target leaf as.

    jax arrays restore with the target's own sharding, so a tree saved on a
    GPU restores onto the CPU (or vice versa) instead of onto the devices
    recorded in the checkpoint; numpy leaves and Python scalars restore as
    themselves.
    """
    if isinstance(leaf, jax.Array):
        return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype, sharding=leaf.sharding)
    if isinstance(leaf, jax.ShapeDtypeStruct):
        sharding = leaf.sharding if leaf.sharding is not None else _default_sharding()
        return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype, sharding=sharding)
    if isinstance(leaf, np.ndarray):
        return leaf
    # np.generic scalars are left out on purpose: orbax cannot save them.
    if isinstance(leaf, (bool, int, float)):
        return leaf
    raise TypeError(f"unsupported target leaf of type {type(leaf).__name__}")


def _match_leaf(restored: Any, target: Any) -> Any:
    """Return `restored` as the target leaf's kind; raise if dtype/shape differ.

    Orbax casts to the requested dtype already; this guard makes "exactly the
    target's dtypes and shapes" hold even if that behaviour changes.
    """
    if isinstance(target, (bool, int, float)):
        # orbax may hand back a numpy scalar; the state wants the Python type.
        return type(target)(np.asarray(restored).item())
    want = (np.dtype(target.dtype), tuple(target.shape))
    got = (np.dtype(restored.dtype), tuple(restored.shape))
    if got != want:
        raise ValueError(f"leaf restored as {got[0].name}{got[1]}, target is {want[0].name}{want[1]}")
    return restored


class TreeCheckpointer:
    """A synchronous Orbax checkpointer of single-host pytrees (created on first use; `close()` releases it)."""

    def __init__(self) -> None:
        self._checkpointer: ocp.Checkpointer | None = None

    def _ckptr(self) -> ocp.Checkpointer:
        if self._checkpointer is None:
            self._checkpointer = ocp.Checkpointer(ocp.StandardCheckpointHandler())
        return self._checkpointer

    def save(self, path: Path, tree: Any) -> None:
        """Write `tree` to the new directory `path`; returns once every file and thread of the save is done."""
        threads_before = set(threading.enumerate())
        try:
            ckptr = self._ckptr()
            ckptr.save(path, args=ocp.args.StandardSave(_pack(tree)))
            # No-op for the synchronous Checkpointer; kept so an async one
            # swapped in later still finishes before the caller goes on.
            wait = getattr(ckptr, "wait_until_finished", None)
            if wait is not None:
                wait()
        finally:
            _join_new_threads(threads_before)

    def _restore(self, path: Path, target: Any) -> Any:
        t_leaves, t_def = jax.tree_util.tree_flatten(target)
        abstract = {k: _abstract_leaf(t_leaves[int(k)]) for k in _pack(target)}
        restored = self._ckptr().restore(path, args=ocp.args.StandardRestore(abstract))
        if set(restored) != set(abstract):
            raise ValueError("restored tree structure differs from the target's")
        leaves = [_match_leaf(restored[str(i)], t) if str(i) in restored else t for i, t in enumerate(t_leaves)]
        return jax.tree_util.tree_unflatten(t_def, leaves)

    def restore(self, path: Path, target: Any) -> Any:
        """Read the checkpoint at `path` into the structure, dtypes and shapes of `target`.

        `target`: a pytree of jax / numpy arrays, Python scalars or jax.ShapeDtypeStruct. Any failure raises
        TreeReadError with a one-line message (the full traceback goes to the debug log).
        """
        error = None
        with _quiet_abandoned_orbax_reads():
            try:
                return self._restore(path, target)
            except Exception as e:
                # Log the full traceback, then let the exception go: its frames
                # keep orbax's abandoned reads alive until it is dropped.
                _LOG.debug("restoring %s failed", path, exc_info=e)
                error = one_line(e)
            gc.collect()
        raise TreeReadError(error)

    def close(self) -> None:
        if self._checkpointer is not None:
            self._checkpointer.close()
            self._checkpointer = None
