"""Every algorithm's entry points by name (`runner_for(algo)`, `harness_for(cfg, ...)`) and the baselines' presets.

The names and modules are the registry's (mairl_jax/algos.py): this module only imports `AlgoInfo.module`.

Every baseline is a `loop.Harness` trained by the one host loop (`loop.train`, as MAIRL in `runner.run`);
its runner is `run(cfg) -> summary dict` and writes the same run directory as `runner.run`:
config.json, metrics.jsonl, checkpoints/, demos.npz (GridWorld), learning_curve.png, summary.json, and on
GridWorld reward_heatmaps.png plus reward_pearson / reward_epic where the method learns a reward.

Presets: the CLI builds a Config from `config.preset_config` (MAIRL's defaults). A baseline replaces the
fields it tunes (`PRESETS` in its module, keyed (algo, env, preset), (algo, env, "*"), (algo, family, preset)
or (algo, family, "*"), the first found; family: the env's registered preset family) wherever the Config still
holds that MAIRL default, so a field given on the command line wins (unless it is given with exactly the MAIRL
default value).
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
from typing import Callable

from mairl_jax import algos
from mairl_jax.config import Config, env_family, preset_config
from mairl_jax.run.inputs import load_expert
from mairl_jax.run.loop import Harness, train
from mairl_jax.store.rundir import prepare_run_dir


def module_of(algo: str):
    """The module of a registered algorithm (ValueError, one line, for an unknown name)."""
    if algo not in algos.REGISTRY:  # the API's message (the CLI says `--algo X: must be one of ...` before this)
        raise ValueError(f"unknown baseline algo {algo!r} (choose from {', '.join(algos.names())})")
    return importlib.import_module(algos.REGISTRY[algo].module)


def runner_for(algo: str) -> Callable[[Config], dict]:
    """The run(cfg) -> summary function of an algorithm."""
    return module_of(algo).run  # cfg comes from config_for (the CLI builds it so), so flags given by the user win


def config_for(algo: str, env: str = "gridworld", preset: str = "paper", **top) -> Config:
    """The effective Config of an algorithm: MAIRL's preset_config with the algorithm's preset (if any) applied."""
    return with_preset(preset_config(env, preset, algo=algo, **top))


def with_preset(cfg: Config) -> Config:
    """Applies the preset of (cfg.algo, cfg.env, cfg.preset) to the fields still at MAIRL's default."""
    presets = getattr(module_of(cfg.algo), "PRESETS", {})
    kind = env_family(cfg.env)
    overrides = presets.get((cfg.algo, cfg.env, cfg.preset)) or presets.get((cfg.algo, cfg.env, "*")) or \
        presets.get((cfg.algo, kind, cfg.preset)) or presets.get((cfg.algo, kind, "*"), {})
    default = preset_config(cfg.env, cfg.preset)
    changes = {}
    for section, fields in overrides.items():
        cur, dft = getattr(cfg, section), getattr(default, section)
        if dataclasses.is_dataclass(cur):
            kept = {k: v for k, v in fields.items() if getattr(cur, k) == getattr(dft, k)}
            changes[section] = dataclasses.replace(cur, **kept)
        elif cur == dft:
            changes[section] = fields
    return dataclasses.replace(cfg, **changes)


def harness_for(cfg: Config, env, demos, expert) -> Harness:
    """The Harness of cfg.algo: its module's `harness` (ValueError if it has none: no training loop)."""
    build = getattr(module_of(cfg.algo), "harness", None)
    if build is None:
        raise ValueError(f"{cfg.algo} has no training loop")
    takes_demos = "demos" in inspect.signature(build).parameters
    return build(cfg, env, demos, expert) if takes_demos else build(cfg, env, expert)


def bind_data(chunk: Callable, data) -> Callable:
    """state -> chunk(state, data): a jitted chunk with its (traced, not constant-folded) data bound."""
    return lambda state: chunk(state, data)


def run_loop(cfg: Config, env, demos, harness: Harness) -> dict:
    """Trains (or resumes) a baseline through the shared host loop (loop.train)."""
    return train(cfg, env, demos, harness)


def start(cfg: Config):
    """Common set-up of a runner (cfg taken as given): (cfg, env, demos, expert transitions); writes config.json."""
    if cfg.run_dir is None:
        cfg = dataclasses.replace(cfg, run_dir=f"runs/{cfg.env}-{cfg.algo}-s{cfg.seed}")
    run_dir = prepare_run_dir(cfg)
    env, demos, expert = load_expert(cfg, run_dir)
    return cfg, env, demos, expert
