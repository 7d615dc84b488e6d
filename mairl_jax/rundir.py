"""The run directory around the checkpoints: `prepare_dir` creates it and guards its config.json.

    <run_dir>/config.json     the config the run was made with (`write_config`); a rerun with another config is
                              refused with the diff (`check_config`, ConfigMismatchError) unless --force-new,
                              except a raised train.iterations (EXTENDABLE): the run continues from its last
                              checkpoint; `finished_summary` tells a rerun of a finished run that it has nothing to do
    <run_dir>/checkpoints/    checkpoint.CheckpointStore
    <run_dir>/metrics.jsonl, summary.json, ...   the run's outputs (cleared by --force-new)
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Any, Optional

from mairl_jax.config import Config, to_dict
from mairl_jax.fsio import atomic_write_text, one_line

_CONFIG = "config.json"
_MISSING = object()
EXTENDABLE = ("train.iterations",)  # config keys a rerun may raise: the run goes on from its last checkpoint


class ConfigMismatchError(ValueError):
    """A run directory was made with another config; the message holds a diff."""


def write_config(run_dir: str | os.PathLike, config: dict) -> None:
    """Write `config` to run_dir/config.json (sorted keys, indent 2), atomically."""
    text = json.dumps(config, sort_keys=True, indent=2) + "\n"
    atomic_write_text(Path(run_dir) / _CONFIG, text)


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


def _raised(old: Any, new: Any) -> bool:
    numbers = tuple(type(x) in (int, float) for x in (old, new))
    return all(numbers) and new > old


def config_defaults(prefix: str = "") -> dict[str, Any]:
    """{prefix + dotted key: value} of every Config field's dataclass default (JSON values): what a key that a
    saved config.json predates loads as (config.from_dict)."""
    return {prefix + k: v for k, v in _flatten(json.loads(json.dumps(to_dict(Config())))).items()}


def check_config(run_dir: str | os.PathLike, config: dict, extendable: tuple[str, ...] = (),
                 missing_as: Optional[dict] = None) -> dict[str, tuple]:
    """Raise ConfigMismatchError if run_dir/config.json differs from `config`, except for raised `extendable` keys.

    Both sides are compared after a JSON round trip (so tuples equal lists);
    the message lists every differing dotted key as ``old -> new``. A key the
    saved file lacks counts as its value in `missing_as` ({dotted key: value}, e.g.
    config_defaults(): fields added after the run was made). A missing
    config.json passes. Returns {dotted key: (old, new)} of the extendable keys
    whose value `config` raises (nothing else may differ then).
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
    current = json.loads(json.dumps(config))
    if saved == current:
        return {}
    new = _flatten(current)
    defaults = {key: value for key, value in (missing_as or {}).items() if key in new}  # not keys the record omits
    old = {**defaults, **(_flatten(saved) if isinstance(saved, dict) else {"": saved})}
    changed = {key: (old.get(key, _MISSING), new.get(key, _MISSING)) for key in old.keys() | new.keys()
               if old.get(key, _MISSING) != new.get(key, _MISSING)}
    if all(key in extendable and _raised(*values) for key, values in changed.items()):
        return changed
    lines = [f"  {key}: {_show(was)} -> {_show(now)}" for key, (was, now) in sorted(changed.items())]
    raise ConfigMismatchError(
        f"run dir {run_dir} was made with another config (use --force-new to start over):\n" + "\n".join(lines)
    )


def prepare_dir(run_dir, record: dict, force_new: bool, outputs=("metrics.jsonl", "summary.json"),
                write: bool = True, extendable: tuple[str, ...] = (), missing_as: Optional[dict] = None) -> Path:
    """Creates run_dir; refuses a changed `record` (config.json) unless force_new, which clears the old run, or
    the change only raises `extendable` keys (then the run is extended: config.json takes the new values).
    missing_as: see check_config."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if force_new:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
        for name in (_CONFIG, *outputs):
            (run_dir / name).unlink(missing_ok=True)
    raised = check_config(run_dir, record, extendable, missing_as)
    if raised:
        what = ", ".join(f"{key} {old} -> {new}" for key, (old, new) in sorted(raised.items()))
        print(f"extending the run in {run_dir}: {what} (continuing from its last checkpoint)", flush=True)
    if write:
        write_config(run_dir, record)
    return run_dir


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
    try:
        check_config(run_dir, run_record(cfg), missing_as=config_defaults())
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (ConfigMismatchError, OSError, ValueError):
        return None  # the run itself reports what is wrong
    done = isinstance(summary, dict) and isinstance(summary.get("iterations"), int)
    return summary if done and summary["iterations"] >= cfg.train.iterations else None
