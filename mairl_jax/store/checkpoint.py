"""Reliable checkpoints for training runs: `CheckpointStore` (steps, atomic commits, digests, retention).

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

Orbax gives atomic saves but does not checksum contents; `digest.state_digest`
in the sidecar is what lets a restore detect flipped or truncated files, a
state directory swapped for another one, or a torn write after a power cut.

A save the file system refuses (disk full, ...) raises CheckpointWriteError, one line, after removing its
staging directory: the newest committed step is unchanged and stays the resume point. `read_only=True`
(loaders) never creates, renames or deletes anything: a bad step is skipped, not set aside.

Assumptions: one writer process per directory on a local (POSIX) file system;
single-host states (every array fully addressable from this process).

Orbax itself is behind `orbax_tree.TreeCheckpointer`; the run directory around the store (config.json and
its guard) is `rundir.py`.
"""
from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import os
import re
import shutil
import time
import uuid
import warnings
from pathlib import Path
from typing import Any

from mairl_jax.store.digest import state_digest
# A module-level name, looked up at each save: tests replace it to crash or observe the sidecar write.
from mairl_jax.store.fsio import atomic_write_text as _atomic_write_text
from mairl_jax.store.fsio import fsync_dir, one_line, step_numbers, to_jsonable
from mairl_jax.store.orbax_tree import TreeCheckpointer, TreeReadError

_STATE = "state"
_SIDECAR = "meta.json"
_STAGING_PREFIX = ".staging-"
_TRASH_PREFIX = ".trash-"
# Orbax's own temporary-directory marker; such a directory is never complete.
_ORBAX_TMP_MARK = ".orbax-checkpoint-tmp"
_SIDECAR_FORMAT = 1


class CheckpointError(RuntimeError):
    """A checkpoint cannot be saved or restored (one-line message)."""


class CheckpointWriteError(CheckpointError):
    """A save failed for the file system (disk full, no permission, ...); the newest committed step is unchanged
    and stays the resume point (the CLI exits 4)."""


class CheckpointWarning(UserWarning):
    """A checkpoint step was skipped or leftovers were cleaned up."""


@contextlib.contextmanager
def _quiet_absl():
    """Orbax's save threads report a failure on the `absl` logger (ERROR, with a traceback) before it is raised;
    the caller turns the raised error into one line, so those records are dropped for the duration."""
    logger = logging.getLogger("absl")
    old = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(old)


def _os_error_in(exc: BaseException) -> OSError | None:
    """The OSError an exception is or was caused by (orbax / tensorstore wrap the file system's errors); or one
    rebuilt from a message that names ENOSPC / EDQUOT / EROFS / EACCES (tensorstore reports them as text)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, OSError):
            return exc
        seen.add(id(exc))
        text = str(exc)
        m = re.search(r"os_error_code='(\d+)'", text)  # tensorstore's own spelling
        if m and int(m.group(1)) in errno.errorcode:
            return OSError(int(m.group(1)), os.strerror(int(m.group(1))))
        for code in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES):
            if os.strerror(code) in text or errno.errorcode[code] in text:
                return OSError(code, os.strerror(code))
        exc = exc.__cause__ or exc.__context__
    return None


class CheckpointStore:
    """Atomic, content-checked checkpoints of a training state, one dir per step."""

    def __init__(
        self,
        directory: str | os.PathLike,
        max_to_keep: int = 3,
        keep_best: bool = True,
        read_only: bool = False,
    ) -> None:
        """Open (and create if needed) a checkpoint directory.

        `max_to_keep` newest steps are kept; with `keep_best` the step with the
        highest score is kept as well. `read_only` (loaders: reward.load,
        actor.load): nothing under the directory is ever created, renamed or
        removed; restore_latest skips bad steps and leftovers without touching
        them (setting them aside is the trainer's job).
        """
        if max_to_keep < 1:
            raise ValueError("max_to_keep must be >= 1 (the newest step is always kept)")
        # Orbax wants absolute paths; resolving also makes messages unambiguous.
        self.directory = Path(os.path.abspath(os.fspath(directory)))
        self.read_only = bool(read_only)
        if not self.read_only:
            self.directory.mkdir(parents=True, exist_ok=True)
        self.max_to_keep = int(max_to_keep)
        self.keep_best = bool(keep_best)
        self._trees = TreeCheckpointer()

    # -- paths and listing -------------------------------------------------

    def _step_dir(self, step: int) -> Path:
        return self.directory / f"step_{step}"

    def steps(self) -> list[int]:
        """Committed step numbers on disk, ascending (contents not verified)."""
        return step_numbers(self.directory)

    def _read_sidecar(self, step: int) -> dict:
        """Parse a step's sidecar; raise CheckpointError if missing or malformed."""
        path = self._step_dir(step) / _SIDECAR
        try:
            meta = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CheckpointError(f"step {step}: sidecar missing at {path}") from None
        except (OSError, ValueError) as e:
            raise CheckpointError(f"step {step}: unreadable sidecar {path} ({one_line(e)})") from e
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
        if self.read_only:
            raise CheckpointError(f"cannot save step {step} in {self.directory}: opened read-only")
        step = int(step)
        existing = self.steps()
        if step < 0 or (existing and step <= existing[-1]):
            latest = existing[-1] if existing else None
            raise CheckpointError(f"cannot save step {step} in {self.directory}: latest step is {latest}")
        digest = state_digest(state)
        final = self._step_dir(step)
        staging = self.directory / f"{_STAGING_PREFIX}step_{step}-{uuid.uuid4().hex[:12]}"
        try:
            staging.mkdir()
            self._write_staged(staging, step, state, digest, metrics, score)
            # The commit point: one rename publishes state and sidecar together.
            os.rename(staging, final)
        except BaseException as e:
            # A failed save must not leave a half-written directory behind.
            shutil.rmtree(staging, ignore_errors=True)
            if isinstance(e, OSError):
                raise self._write_error(step, existing, e) from None
            if isinstance(e, CheckpointError) and not isinstance(e, CheckpointWriteError) and \
                    isinstance(e.__cause__, OSError):
                raise self._write_error(step, existing, e.__cause__) from None
            raise
        fsync_dir(self.directory)
        self._prune()

    def _write_error(self, step: int, existing: list[int], err: OSError) -> CheckpointWriteError:
        """The one-line error of a save the file system refused (the previous step stays the resume point)."""
        reason = err.strerror or one_line(err)
        kept = f"step {existing[-1]} stays the resume point" if existing else "no earlier checkpoint"
        return CheckpointWriteError(f"saving step {step} to {self.directory} failed: {reason} ({kept})")

    def _write_staged(
        self, staging: Path, step: int, state: Any, digest: str, metrics: dict | None, score: float | None
    ) -> None:
        """Write the orbax checkpoint and then the sidecar into `staging`."""
        try:
            with _quiet_absl():  # orbax's threads log a failed write with its traceback; ours is the one line
                self._trees.save(staging / _STATE, state)  # every thread of the save is done before the sidecar
        except Exception as e:
            cause = _os_error_in(e)
            raise CheckpointError(f"saving step {step} to {staging} failed: {one_line(e)}") from (cause or e)
        meta = {
            "format": _SIDECAR_FORMAT,
            "step": step,
            "digest": digest,
            "metrics": metrics or {},
            "score": None if score is None else float(score),
            "saved_at": time.time(),
        }
        text = json.dumps(meta, sort_keys=True, indent=2, default=to_jsonable) + "\n"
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
        fsync_dir(self.directory)
        shutil.rmtree(trash, ignore_errors=True)

    def _prune(self) -> None:
        """Apply the retention rule to the steps on disk."""
        keep = self._keep_set()
        for step in self.steps():
            if step not in keep:
                self._remove_dir(self._step_dir(step))

    # -- restoring ---------------------------------------------------------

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
        try:
            state = self._trees.restore(state_dir, target)
        except TreeReadError as e:
            raise CheckpointError(f"step {step}: cannot restore {state_dir} ({e})") from None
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
        fsync_dir(self.directory)
        return dest

    def restore_latest(self, target: Any) -> tuple[int, Any] | None:
        """Restore the newest good step as ``(step, state)``; None if there is none.

        Bad steps are skipped with a warning (newest first). Bad steps newer
        than the one restored are renamed to ``step_N.corrupt-*`` so training
        can save those step numbers again (not when read-only: a loader never
        writes into a run dir). Raises CheckpointError if steps
        exist but none is usable (then nothing is renamed).
        """
        if not self.read_only:
            self._clean_leftovers()
        elif not self.directory.is_dir():
            return None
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
            for b in [] if self.read_only else bad:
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
        self._trees.close()

    def __enter__(self) -> "CheckpointStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
