"""The run directory around the checkpoints: `prepare_dir` creates it and guards its config.json.

    <run_dir>/config.json     the config the run was made with (`write_config`); a rerun with another config is
                              refused with the diff (`check_config`, ConfigMismatchError) unless --force-new
    <run_dir>/checkpoints/    checkpoint.CheckpointStore
    <run_dir>/metrics.jsonl, summary.json, ...   the run's outputs (cleared by --force-new)
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Any

from mairl_jax.config import Config, to_dict
from mairl_jax.fsio import atomic_write_text, one_line

_CONFIG = "config.json"
_MISSING = object()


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
            f"run dir {run_dir} has an unreadable {_CONFIG} ({one_line(e)}); use --force-new to start over"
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


def prepare_dir(run_dir, record: dict, force_new: bool, outputs=("metrics.jsonl", "summary.json"),
                write: bool = True) -> Path:
    """Creates run_dir; refuses a changed `record` (config.json) unless force_new, which clears the old run."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if force_new:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
        for name in (_CONFIG, *outputs):
            (run_dir / name).unlink(missing_ok=True)
    check_config(run_dir, record)
    if write:
        write_config(run_dir, record)
    return run_dir


def prepare_run_dir(cfg: Config) -> Path:
    """The run dir of one run (config.json = the config); see prepare_dir."""
    return prepare_dir(cfg.run_dir, to_dict(dataclasses.replace(cfg, force_new=False)), cfg.force_new)
