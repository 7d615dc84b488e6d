"""The run directory around the checkpoints: `prepare_dir` creates it, locks it and guards its config.json.

    <run_dir>/config.json     the config the run was made with (`write_config`); a rerun with another config is
                              refused with the diff (`check_config`, ConfigMismatchError) unless --force-new,
                              except a raised train.iterations (EXTENDABLE): the run continues from its last
                              checkpoint; `finished_summary` tells a rerun of a finished run that it has nothing to do.
                              Where the run dir is (run_dir, spelled `DIR/`, `DIR/./x` or moved) is not part of
                              what is compared (NOT_COMPARED): a run dir is its identity, not its spelling
    <run_dir>/.extending.json an extend in progress (`settle_extension`): the config.json and iteration count from
                              before it, written (atomically) before config.json takes the raised count; while no
                              checkpoint past that count exists, the next start puts the old config.json back, so
                              an extend killed (even by SIGKILL) before it saved anything leaves the run as it was
    <run_dir>/.lock           flock'ed by the process that runs in it (`lock`), for the whole run; the OS releases it
                              when the process ends, kill -9 included; a second process is refused (RunDirBusyError)
    <run_dir>/checkpoints/    checkpoint.CheckpointStore
    <run_dir>/metrics.jsonl, summary.json, ...   the run's outputs (cleared by --force-new)
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import json
import os
import shutil
import signal
from pathlib import Path
from typing import Any, Optional

from mairl_jax.config import RETIRED, Config, flatten, to_dict
from mairl_jax.store.fsio import atomic_write_text, one_line, step_numbers

_CONFIG = "config.json"
EXTENDING = ".extending.json"  # an extend's undo record (`settle_extension`); cli.RunDirGuard restores it too
_MISSING = object()
EXTENDABLE = ("train.iterations",)  # config keys a rerun may raise: the run goes on from its last checkpoint
NOT_COMPARED = ("run_dir", "config.run_dir")  # where a run is (a single run's, a sweep point's record) is not what
_LOCK = ".lock"
_HELD: dict[str, int] = {}  # resolved run dir -> the fd of its flock'ed .lock (this process)
# Testing aid (tests/test_run_extend.py): SIGKILL this process right after an extend rewrote config.json, the
# moment at which an extend's kill once left the raised count behind. An environment variable: in no config.
FAULT_KILL_ENV = "MAIRL_FAULT_KILL_AFTER_EXTEND"


class ConfigMismatchError(ValueError):
    """A run directory was made with another config; the message holds a diff."""


class RunDirBusyError(OSError):
    """Another process holds the run directory's lock (errno EBUSY; one line through cli.io_message)."""


def lock(run_dir: str | os.PathLike) -> None:
    """Takes run_dir/.lock (fcntl.flock, exclusive, non-blocking) for the rest of the run, or raises RunDirBusyError.

    Held until `release` (the CLI releases at the end of a run) or the process ends (the OS drops it, kill -9
    included). Re-entrant within a process: a sweep's point and seed dirs, a rerun in the same process."""
    key = os.path.realpath(run_dir)
    if key in _HELD:
        return
    path = Path(key) / _LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        holder = _holder(fd)
        os.close(fd)
        if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise
        raise RunDirBusyError(errno.EBUSY, f"in use by another run{holder}; wait for it to end or choose another "
                                           "--run-dir", str(run_dir)) from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD[key] = fd


def _holder(fd: int) -> str:
    """' (pid N)' of the process that wrote the lock file, if it did."""
    try:
        pid = os.pread(fd, 32, 0).decode().strip()
    except OSError:
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


def release(run_dir: str | os.PathLike | None = None) -> None:
    """Releases the lock of run_dir (None: every lock this process holds)."""
    keys = list(_HELD) if run_dir is None else [os.path.realpath(run_dir)]
    for key in keys:
        fd = _HELD.pop(key, None)
        if fd is not None:
            os.close(fd)  # closing the only descriptor drops the flock


def checkpoint_steps(run_dir: str | os.PathLike) -> list[int]:
    """The committed steps (iterations) under run_dir/checkpoints, ascending (contents not verified)."""
    try:
        return step_numbers(Path(run_dir) / "checkpoints")
    except OSError:
        return []


def has_checkpoint(run_dir: str | os.PathLike) -> bool:
    """run_dir/checkpoints holds a committed step (contents not verified)."""
    return bool(checkpoint_steps(run_dir))


def write_config(run_dir: str | os.PathLike, config: dict) -> None:
    """Write `config` to run_dir/config.json (sorted keys, indent 2), atomically."""
    text = json.dumps(config, sort_keys=True, indent=2) + "\n"
    atomic_write_text(Path(run_dir) / _CONFIG, text)


def _show(value: Any) -> str:
    """A config value as it should read in a diff line."""
    if value is _MISSING:
        return "missing"
    if isinstance(value, str):
        return value
    return json.dumps(value, sort_keys=True)


def _raised(old: Any, new: Any) -> bool:
    numbers = tuple(type(x) in (int, float) for x in (old, new))
    return all(numbers) and new > old


def config_defaults(prefix: str = "") -> dict[str, Any]:
    """{prefix + dotted key: value} of every Config field's dataclass default (JSON values): what a key that a
    saved config.json predates loads as (config.from_dict)."""
    return {prefix + k: v for k, v in flatten(json.loads(json.dumps(to_dict(Config())))).items()}


def check_config(run_dir: str | os.PathLike, config: dict, extendable: tuple[str, ...] = (),
                 missing_as: Optional[dict] = None, ignore: tuple[str, ...] = NOT_COMPARED) -> dict[str, tuple]:
    """Raise ConfigMismatchError if run_dir/config.json differs from `config`, except for raised `extendable` keys.

    Both sides are compared after a JSON round trip (so tuples equal lists);
    the message lists every differing dotted key as ``old -> new``. A key the
    saved file lacks counts as its value in `missing_as` ({dotted key: value}, e.g.
    config_defaults(): fields added after the run was made). A missing
    config.json passes. Keys in `ignore` (default NOT_COMPARED: where the run
    dir is) are not compared. Returns {dotted key: (old, new)} of the extendable
    keys whose value `config` raises (nothing else may differ then).
    """
    path = Path(run_dir) / _CONFIG
    if not path.exists():
        return {}
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigMismatchError(
            f"run dir {run_dir} has an unreadable {_CONFIG} ({one_line(e)}); use --force-new to start over"
        ) from e
    if not isinstance(saved, dict):
        raise ConfigMismatchError(f"run dir {run_dir} has an unreadable {_CONFIG} (a JSON {type(saved).__name__}, "
                                  "not a config object); move it away, or use --force-new to start over")
    current = json.loads(json.dumps(config))
    if saved == current:
        return {}
    new = flatten(current)
    defaults = {key: value for key, value in (missing_as or {}).items() if key in new}  # not keys the record omits
    old = {key: value for key, value in {**defaults, **flatten(saved)}.items()
           if not (key in RETIRED and value == RETIRED[key])}  # a removed field at the value it always had
    changed = {key: (old.get(key, _MISSING), new.get(key, _MISSING)) for key in old.keys() | new.keys()
               if old.get(key, _MISSING) != new.get(key, _MISSING) and key not in ignore}
    if not changed:
        return {}
    if all(key in extendable and _raised(*values) for key, values in changed.items()):
        return changed
    lines = [f"  {key}: {_show(was)} -> {_show(now)}" for key, (was, now) in sorted(changed.items())]
    raise ConfigMismatchError(
        f"run dir {run_dir} was made with another config (use --force-new to start over):\n" + "\n".join(lines)
    )


def prepare_dir(run_dir, record: dict, force_new: bool, outputs=("metrics.jsonl", "summary.json"),
                write: bool = True, extendable: tuple[str, ...] = (), missing_as: Optional[dict] = None) -> Path:
    """Creates run_dir and locks it (`lock`, when `write`: the process that writes it); refuses a changed `record`
    (config.json) unless force_new, which clears the old run, or the change only raises `extendable` keys (then
    the run is extended: config.json takes the new values, after EXTENDING recorded the old ones; an earlier
    extend's record is settled first, `settle_extension`). missing_as: see check_config."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if write:
        lock(run_dir)
    if force_new:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
        for name in (_CONFIG, EXTENDING, *outputs):
            (run_dir / name).unlink(missing_ok=True)
    if write:  # an earlier extend killed before it saved anything: config.json as it was before it
        settle_extension(run_dir)
    raised = check_config(run_dir, record, extendable, missing_as)
    if raised:
        print(extending_message(run_dir, raised), flush=True)
    if write:
        if "train.iterations" in raised:
            begin_extension(run_dir, raised["train.iterations"][0])
        write_config(run_dir, record)
        if raised and os.environ.get(FAULT_KILL_ENV):
            os.kill(os.getpid(), signal.SIGKILL)
    return run_dir


def begin_extension(run_dir: Path, iterations: int) -> None:
    """Writes run_dir/EXTENDING (atomically, before config.json is rewritten): config.json as it is now and its
    train.iterations (the count the run had before the extend), for `settle_extension`."""
    saved = json.loads((run_dir / _CONFIG).read_text(encoding="utf-8"))  # check_config has just parsed it
    atomic_write_text(run_dir / EXTENDING, json.dumps({"iterations": iterations, "config": saved}, sort_keys=True,
                                                      indent=2) + "\n")


def settle_extension(run_dir: str | os.PathLike) -> None:
    """Ends the extend recorded in run_dir/EXTENDING (none: nothing to do; the caller holds the run dir's lock).

    A checkpoint past the recorded count: the extend got somewhere and its config.json stands. None: nothing of
    it was saved (it was killed before its first checkpoint), so config.json is put back as it was and the
    metrics.jsonl rows past the count (written before a checkpoint) are dropped, as a resume would drop them;
    then the original command and the extended one are both accepted. The record goes last, so a kill in
    between leaves it to the next start. An unreadable record is dropped (config.json then stands, as it
    did before records existed)."""
    run_dir = Path(run_dir)
    path = run_dir / EXTENDING
    try:
        pending = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return
    except (OSError, ValueError):
        pending = None
    valid = (isinstance(pending, dict) and type(pending.get("iterations")) is int
             and isinstance(pending.get("config"), dict))
    if valid and not any(step > pending["iterations"] for step in checkpoint_steps(run_dir)):
        write_config(run_dir, pending["config"])
        _drop_rows_after(run_dir / "metrics.jsonl", pending["iterations"])
    path.unlink(missing_ok=True)


def _drop_rows_after(path: Path, iteration: int) -> None:
    """Rewrites the JSONL file `path` (atomically) without its rows past `iteration`, if it has any (and
    without a torn last line, as run.logging.read_jsonl reads it; that layer is above this one)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return
    kept = []
    for line in lines:
        try:
            row = json.loads(line)
        except ValueError:  # torn by a kill: the end of what was written
            break
        if not (isinstance(row, dict) and isinstance(row.get("iteration"), int) and row["iteration"] > iteration):
            kept.append(line)
    if len(kept) < len(lines):
        atomic_write_text(path, "".join(line + "\n" for line in kept))


@contextlib.contextmanager
def locked(run_dir: Path):
    """Holds run_dir's lock for the block (`lock`; RunDirBusyError if another process has it); released after
    it only if this call took it (a lock this process held already stays held)."""
    held = os.path.realpath(run_dir) in _HELD
    lock(run_dir)
    try:
        yield
    finally:
        if not held:
            release(run_dir)


def extending_message(run_dir: Path, raised: dict[str, tuple]) -> str:
    """What an extended run says: where it continues from (truthfully: no checkpoint left means iteration 0)."""
    what = ", ".join(f"{key} {old} -> {new}" for key, (old, new) in sorted(raised.items()))
    if has_checkpoint(run_dir):
        return f"extending the run in {run_dir}: {what} (continuing from its last checkpoint)"
    return (f"extending the run in {run_dir}: {what}; but {run_dir / 'checkpoints'} holds no checkpoint (deleted?), "
            "so training starts again from iteration 0")


def run_record(cfg: Config) -> dict:
    """What config.json of a single run holds: the config (force_new is how to run, not what)."""
    return to_dict(dataclasses.replace(cfg, force_new=False))


def prepare_run_dir(cfg: Config) -> Path:
    """The run dir of one run (config.json = run_record); a raised train.iterations extends it; see prepare_dir."""
    return prepare_dir(cfg.run_dir, run_record(cfg), cfg.force_new, extendable=EXTENDABLE, missing_as=config_defaults())


def finished_summary(cfg: Config) -> Optional[dict]:
    """summary.json of cfg.run_dir when it holds a run of exactly cfg that finished all cfg.train.iterations
    (a rerun has nothing to do); None otherwise (no run, another config, stopped early, --force-new)."""
    run_dir = Path(cfg.run_dir)
    if cfg.force_new or not (run_dir / "summary.json").is_file():
        return None
    if (run_dir / EXTENDING).is_file():  # an extend was killed: settle it first (the original command is done)
        with locked(run_dir):
            settle_extension(run_dir)
    try:
        check_config(run_dir, run_record(cfg), missing_as=config_defaults())
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (ConfigMismatchError, OSError, ValueError):
        return None  # the run itself reports what is wrong
    done = isinstance(summary, dict) and isinstance(summary.get("iterations"), int)
    return summary if done and summary["iterations"] >= cfg.train.iterations else None
