"""Reliable checkpoints for training runs.

A run directory managed by :class:`CheckpointStore` looks like this::

    <directory>/
      step_120/               one complete checkpoint, committed by a rename
        state/                the orbax checkpoint of the training state
        meta.json             sidecar: state_digest, metrics, score
      .staging-step_140-.../  a save in progress (or one that crashed)
      .trash-step_80-.../     a deletion in progress (or one that crashed)
      step_160.corrupt-.../   a bad step set aside by restore_latest

Why an orbax ``Checkpointer`` per step directory and not ``CheckpointManager``:

* The content hash must be committed together with the state.  Saving the
  orbax checkpoint and its sidecar into one staging directory and renaming that
  directory into place makes "state + hash" a single atomic unit, so a step
  directory either is complete or does not exist under its final name.
* restore_latest renames bad steps out of the way and retention must read
  scores from our sidecars.  The manager keeps its own in-memory list of steps
  and its own retention (preservation policies), so it would have to be kept
  in sync with changes it did not make; a directory we own outright avoids that.
* A synchronous ``Checkpointer`` has no background commit to wait for; the one
  asyncio worker thread it leaves winding down is joined before ``save()``
  returns, so nothing from a save is still running afterwards.

Orbax gives atomic saves but does not checksum contents; :func:`state_digest`
in the sidecar is what lets a restore detect flipped or truncated files, a
state directory swapped for another one, or a torn write after a power cut.

Assumptions: one writer process per directory on a local (POSIX) file system;
single-host states (every array fully addressable from this process).
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import json
import logging
import math
import os
import re
import shutil
import sys
import threading
import time
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterator

import jax
import numpy as np
import orbax.checkpoint as ocp

__all__ = [
    "CheckpointError",
    "CheckpointStore",
    "CheckpointWarning",
    "ConfigMismatchError",
    "check_config",
    "state_digest",
    "write_config",
]

_LOG = logging.getLogger(__name__)

_STEP_RE = re.compile(r"^step_(\d+)$")
_STATE = "state"
_SIDECAR = "meta.json"
_STAGING_PREFIX = ".staging-"
_TRASH_PREFIX = ".trash-"
# Orbax's own temporary-directory marker; such a directory is never complete.
_ORBAX_TMP_MARK = ".orbax-checkpoint-tmp"
_SIDECAR_FORMAT = 1
# Object reprs in a treedef (e.g. a flax TrainState's static apply_fn) carry a
# memory address that changes between processes; it must not enter the digest.
_ADDRESS_RE = re.compile(r"\s+at\s+0x[0-9a-fA-F]+")
# save() waits at most this long for threads that orbax started and is
# already shutting down (asyncio's default executor winds down lazily).
_THREAD_JOIN_TIMEOUT_S = 10.0


class CheckpointError(RuntimeError):
    """A checkpoint cannot be saved or restored (one-line message)."""


class ConfigMismatchError(ValueError):
    """A run directory was made with another config; the message holds a diff."""


class CheckpointWarning(UserWarning):
    """A checkpoint step was skipped or leftovers were cleaned up."""


# --------------------------------------------------------------------------
# Content digest
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# Small file-system helpers
# --------------------------------------------------------------------------


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """Squash an exception (orbax errors span many lines) into one short line."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    text = f"{type(exc).__name__}: {text}"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _fsync_dir(path: Path) -> None:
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


def _atomic_write_text(path: Path, text: str) -> None:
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
    _fsync_dir(path.parent)


def _to_jsonable(obj: Any) -> Any:
    """json.dumps default: numpy / jax scalars and arrays become Python values."""
    if isinstance(obj, (np.generic, np.ndarray, jax.Array)):
        return np.asarray(obj).tolist()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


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


# --------------------------------------------------------------------------
# Restore targets
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# The store
# --------------------------------------------------------------------------


class CheckpointStore:
    """Atomic, content-checked checkpoints of a training state, one dir per step."""

    def __init__(
        self,
        directory: str | os.PathLike,
        max_to_keep: int = 3,
        keep_best: bool = True,
    ) -> None:
        """Open (and create if needed) a checkpoint directory.

        `max_to_keep` newest steps are kept; with `keep_best` the step with the
        highest score is kept as well.
        """
        if max_to_keep < 1:
            raise ValueError("max_to_keep must be >= 1 (the newest step is always kept)")
        # Orbax wants absolute paths; resolving also makes messages unambiguous.
        self.directory = Path(os.path.abspath(os.fspath(directory)))
        self.directory.mkdir(parents=True, exist_ok=True)
        self.max_to_keep = int(max_to_keep)
        self.keep_best = bool(keep_best)
        self._checkpointer: ocp.Checkpointer | None = None

    # -- paths and listing -------------------------------------------------

    def _step_dir(self, step: int) -> Path:
        return self.directory / f"step_{step}"

    def _ckptr(self) -> ocp.Checkpointer:
        """The synchronous orbax checkpointer, created on first use."""
        if self._checkpointer is None:
            self._checkpointer = ocp.Checkpointer(ocp.StandardCheckpointHandler())
        return self._checkpointer

    def steps(self) -> list[int]:
        """Committed step numbers on disk, ascending (contents not verified)."""
        found = []
        for entry in self.directory.iterdir():
            m = _STEP_RE.match(entry.name)
            if m and entry.is_dir():
                found.append(int(m.group(1)))
        return sorted(found)

    def _read_sidecar(self, step: int) -> dict:
        """Parse a step's sidecar; raise CheckpointError if missing or malformed."""
        path = self._step_dir(step) / _SIDECAR
        try:
            meta = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CheckpointError(f"step {step}: sidecar missing at {path}") from None
        except (OSError, ValueError) as e:
            raise CheckpointError(f"step {step}: unreadable sidecar {path} ({_one_line(e)})") from e
        if not isinstance(meta, dict) or meta.get("step") != step or not isinstance(meta.get("digest"), str):
            raise CheckpointError(f"step {step}: malformed sidecar {path}")
        return meta

    def _scores(self) -> dict[int, float]:
        """Usable scores of the steps on disk (unreadable sidecars are skipped)."""
        scores = {}
        for step in self.steps():
            try:
                score = self._read_sidecar(step).get("score")
            except CheckpointError:
                continue
            if isinstance(score, (int, float)) and not math.isnan(score):
                scores[step] = float(score)
        return scores

    def best_step(self) -> int | None:
        """Step with the highest score on disk (earliest on ties), or None."""
        best, best_score = None, -math.inf
        for step, score in sorted(self._scores().items()):
            if best is None or score > best_score:
                best, best_score = step, score
        return best

    # -- saving ------------------------------------------------------------

    def save(
        self,
        step: int,
        state: Any,
        metrics: dict | None = None,
        score: float | None = None,
    ) -> None:
        """Save `state` as `step`, atomically and synchronously, then prune.

        The step directory appears under its final name only once both the
        orbax checkpoint and the sidecar (state_digest, metrics, score) are on
        disk. Steps must be strictly increasing.
        """
        step = int(step)
        existing = self.steps()
        if step < 0 or (existing and step <= existing[-1]):
            latest = existing[-1] if existing else None
            raise CheckpointError(f"cannot save step {step} in {self.directory}: latest step is {latest}")
        digest = state_digest(state)
        final = self._step_dir(step)
        staging = self.directory / f"{_STAGING_PREFIX}step_{step}-{uuid.uuid4().hex[:12]}"
        staging.mkdir()
        try:
            self._write_staged(staging, step, state, digest, metrics, score)
            # The commit point: one rename publishes state and sidecar together.
            os.rename(staging, final)
        except BaseException:
            # A failed save must not leave a half-written directory behind.
            shutil.rmtree(staging, ignore_errors=True)
            raise
        _fsync_dir(self.directory)
        self._prune()

    def _write_staged(
        self, staging: Path, step: int, state: Any, digest: str, metrics: dict | None, score: float | None
    ) -> None:
        """Write the orbax checkpoint and then the sidecar into `staging`."""
        threads_before = set(threading.enumerate())
        try:
            ckptr = self._ckptr()
            ckptr.save(staging / _STATE, args=ocp.args.StandardSave(_pack(state)))
            # No-op for the synchronous Checkpointer; kept so an async one
            # swapped in later still finishes before the sidecar is written.
            wait = getattr(ckptr, "wait_until_finished", None)
            if wait is not None:
                wait()
        except Exception as e:
            raise CheckpointError(f"saving step {step} to {staging} failed: {_one_line(e)}") from e
        finally:
            _join_new_threads(threads_before)
        meta = {
            "format": _SIDECAR_FORMAT,
            "step": step,
            "digest": digest,
            "metrics": metrics or {},
            "score": None if score is None else float(score),
            "saved_at": time.time(),
        }
        text = json.dumps(meta, sort_keys=True, indent=2, default=_to_jsonable) + "\n"
        _atomic_write_text(staging / _SIDECAR, text)

    def _keep_set(self) -> set[int]:
        """Steps retention keeps: the newest `max_to_keep` plus maybe the best."""
        steps = self.steps()
        keep = set(steps[-self.max_to_keep :])
        if self.keep_best:
            best = self.best_step()
            if best is not None:
                keep.add(best)
        return keep

    def _remove_dir(self, path: Path) -> None:
        """Delete a directory; rename first so a crash never leaves a half step."""
        trash = self.directory / f"{_TRASH_PREFIX}{path.name}-{uuid.uuid4().hex[:12]}"
        os.rename(path, trash)
        _fsync_dir(self.directory)
        shutil.rmtree(trash, ignore_errors=True)

    def _prune(self) -> None:
        """Apply the retention rule to the steps on disk."""
        keep = self._keep_set()
        for step in self.steps():
            if step not in keep:
                self._remove_dir(self._step_dir(step))

    # -- restoring ---------------------------------------------------------

    def _restore_state(self, state_dir: Path, target: Any) -> Any:
        """Read one orbax checkpoint into the structure and dtypes of `target`."""
        t_leaves, t_def = jax.tree_util.tree_flatten(target)
        abstract = {k: _abstract_leaf(t_leaves[int(k)]) for k in _pack(target)}
        restored = self._ckptr().restore(state_dir, args=ocp.args.StandardRestore(abstract))
        if set(restored) != set(abstract):
            raise ValueError("restored tree structure differs from the target's")
        leaves = [_match_leaf(restored[str(i)], t) if str(i) in restored else t for i, t in enumerate(t_leaves)]
        return jax.tree_util.tree_unflatten(t_def, leaves)

    def restore(self, step: int, target: Any) -> Any:
        """Restore `step` into the structure, dtypes and shapes of `target`.

        `target` is a pytree like the saved state (jax/numpy arrays, Python
        scalars, or jax.ShapeDtypeStruct). The restored state's digest must
        match the sidecar; any problem raises CheckpointError.
        """
        step = int(step)
        step_dir = self._step_dir(step)
        if not step_dir.is_dir():
            raise CheckpointError(f"step {step}: no checkpoint at {step_dir}")
        meta = self._read_sidecar(step)
        state_dir = step_dir / _STATE
        error = None
        with _quiet_abandoned_orbax_reads():
            try:
                state = self._restore_state(state_dir, target)
            except Exception as e:
                # Log the full traceback, then let the exception go: its frames
                # keep orbax's abandoned reads alive until it is dropped.
                _LOG.debug("restoring step %d from %s failed", step, state_dir, exc_info=e)
                error = _one_line(e)
            if error is not None:
                gc.collect()
        if error is not None:
            raise CheckpointError(f"step {step}: cannot restore {state_dir} ({error})")
        digest = state_digest(state)
        if digest != meta["digest"]:
            raise CheckpointError(f"step {step}: content digest mismatch in {step_dir} (files altered or damaged)")
        return state

    def _leftovers(self) -> list[Path]:
        """Directories of saves or deletions that never finished."""
        return [
            entry
            for entry in self.directory.iterdir()
            if entry.name.startswith((_STAGING_PREFIX, _TRASH_PREFIX)) or _ORBAX_TMP_MARK in entry.name
        ]

    def _clean_leftovers(self) -> None:
        """Delete leftovers of unfinished saves, with a single warning."""
        leftovers = self._leftovers()
        if not leftovers:
            return
        names = ", ".join(sorted(p.name for p in leftovers))
        warnings.warn(
            f"removing {len(leftovers)} unfinished checkpoint save(s) in {self.directory}: {names}",
            CheckpointWarning,
            stacklevel=3,
        )
        for path in leftovers:
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)

    def _set_aside(self, step: int) -> Path:
        """Rename a bad step out of the way (kept for inspection, not listed)."""
        dest = self.directory / f"step_{step}.corrupt-{uuid.uuid4().hex[:8]}"
        os.rename(self._step_dir(step), dest)
        _fsync_dir(self.directory)
        return dest

    def restore_latest(self, target: Any) -> tuple[int, Any] | None:
        """Restore the newest good step as ``(step, state)``; None if there is none.

        Bad steps are skipped with a warning (newest first). Bad steps newer
        than the one restored are renamed to ``step_N.corrupt-*`` so training
        can save those step numbers again. Raises CheckpointError if steps
        exist but none is usable (then nothing is renamed).
        """
        self._clean_leftovers()
        steps = self.steps()
        if not steps:
            return None
        bad = []
        for step in reversed(steps):
            try:
                state = self.restore(step, target)
            except CheckpointError as e:
                warnings.warn(
                    f"skipping checkpoint step {step} at {self._step_dir(step)}: {e}",
                    CheckpointWarning,
                    stacklevel=2,
                )
                bad.append(step)
                continue
            for b in bad:
                dest = self._set_aside(b)
                warnings.warn(
                    f"moved bad checkpoint step {b} to {dest}; resuming from step {step}",
                    CheckpointWarning,
                    stacklevel=2,
                )
            return step, state
        raise CheckpointError(f"no usable checkpoint in {self.directory} (tried steps {steps})")

    def close(self) -> None:
        """Release orbax resources; the store must not be used afterwards."""
        if self._checkpointer is not None:
            self._checkpointer.close()
            self._checkpointer = None

    def __enter__(self) -> "CheckpointStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --------------------------------------------------------------------------
# Run config
# --------------------------------------------------------------------------

_CONFIG = "config.json"
_MISSING = object()


def write_config(run_dir: str | os.PathLike, config: dict) -> None:
    """Write `config` to run_dir/config.json (sorted keys, indent 2), atomically."""
    text = json.dumps(config, sort_keys=True, indent=2) + "\n"
    _atomic_write_text(Path(run_dir) / _CONFIG, text)


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """Nested dicts to {'a.b': value}; an empty dict stays a value of its own."""
    flat = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _show(value: Any) -> str:
    """A config value as it should read in a diff line."""
    if value is _MISSING:
        return "missing"
    if isinstance(value, str):
        return value
    return json.dumps(value, sort_keys=True)


def check_config(run_dir: str | os.PathLike, config: dict) -> None:
    """Raise ConfigMismatchError if run_dir/config.json differs from `config`.

    Both sides are compared after a JSON round trip (so tuples equal lists);
    the message lists every differing dotted key as ``old -> new``. A missing
    config.json passes.
    """
    path = Path(run_dir) / _CONFIG
    if not path.exists():
        return
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigMismatchError(
            f"run dir {run_dir} has an unreadable {_CONFIG} ({_one_line(e)}); use --force-new to start over"
        ) from e
    current = json.loads(json.dumps(config))
    if saved == current:
        return
    old = _flatten(saved) if isinstance(saved, dict) else {"": saved}
    new = _flatten(current)
    lines = [
        f"  {key}: {_show(old.get(key, _MISSING))} -> {_show(new.get(key, _MISSING))}"
        for key in sorted(old.keys() | new.keys())
        if old.get(key, _MISSING) != new.get(key, _MISSING)
    ]
    raise ConfigMismatchError(
        f"run dir {run_dir} was made with another config (use --force-new to start over):\n" + "\n".join(lines)
    )
