"""The baselines' registry (`runner_for(algo)`), their presets, and the one small host loop they share.

Every baseline runner is `run(cfg) -> summary dict` and writes the same run directory as `runner.run`:
config.json, metrics.jsonl, checkpoints/, demos.npz (GridWorld), learning_curve.png, summary.json, and on
GridWorld reward_heatmaps.png plus reward_pearson / reward_epic where the method learns a reward.

Presets: the CLI builds a Config from `config.preset_config` (MAIRL's defaults). A baseline replaces the
fields it tunes (`PRESETS` in its module, keyed (algo, env, preset), (algo, env, "*") or (algo, "continuous", "*")) wherever the Config still holds that MAIRL default, so a field
given on the command line wins (unless it is given with exactly the MAIRL default value).
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import time
from pathlib import Path
from typing import Any, Callable, Optional

import jax
import numpy as np

from mairl_jax import checkpoint as ckpt
from mairl_jax import data, evaluate, plots
from mairl_jax.config import Config, preset_config
from mairl_jax.logging import Progress
from mairl_jax.runner import (check_schedule, expert_demos, make_env, metrics_row, prepare_run_dir, reference_returns,
                              resume)

# algo -> module under mairl_jax.baselines exposing run(cfg) -> summary
_MODULES = {
    "bc": "bc", "gail": "gail", "airl": "gail", "mgail": "mgail", "gan_gcl": "gan_gcl",
    "maxent_irl": "tabular_runner", "lp_irl": "tabular_runner",
}
ALGOS = tuple(_MODULES)


def runner_for(algo: str) -> Callable[[Config], dict]:
    """The run(cfg) -> summary function of a baseline algorithm."""
    if algo not in _MODULES:
        raise ValueError(f"unknown baseline algo {algo!r} (choose from {', '.join(ALGOS)})")
    module = importlib.import_module(f"mairl_jax.baselines.{_MODULES[algo]}")
    return module.run  # cfg comes from config_for (the CLI builds it so), so flags given by the user win


def config_for(algo: str, env: str = "gridworld", preset: str = "paper", **top) -> Config:
    """The effective Config of a baseline: MAIRL's preset_config with the baseline's preset applied."""
    return with_preset(preset_config(env, preset, algo=algo, **top))


def with_preset(cfg: Config) -> Config:
    """Applies the baseline preset of (cfg.algo, cfg.env, cfg.preset) to the fields still at MAIRL's default."""
    module = importlib.import_module(f"mairl_jax.baselines.{_MODULES[cfg.algo]}")
    presets = getattr(module, "PRESETS", {})
    kind = "gridworld" if cfg.env == "gridworld" else "continuous"  # the two families preset_config knows
    overrides = presets.get((cfg.algo, cfg.env, cfg.preset)) or presets.get((cfg.algo, cfg.env, "*")) or \
        presets.get((cfg.algo, kind, "*"), {})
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


@dataclasses.dataclass(frozen=True)
class Harness:
    """What the shared host loop needs from one baseline (all functions of an explicit state)."""

    title: str
    """Plot title, e.g. 'GAIL' or 'AIRL(s)'."""
    init: Callable[[jax.Array], Any]
    """key -> fresh state; the state has `iteration` and `env_steps` ([] int32)."""
    chunk: Callable[[Any], tuple[Any, dict]]
    """state -> (state, metrics {name: [K]}) over cfg.train.iters_per_chunk iterations (jitted, data bound)."""
    act_fn: Callable[[Any, bool], Callable]
    """(state, deterministic) -> act_fn(obs [E, do], key) -> action [E, da] for evaluate.episode_returns."""
    learned_reward: Optional[Callable[[Any], np.ndarray]] = None
    """GridWorld: state -> learned reward [S, A] (None: the method has no reward to recover)."""
    curve_keys: tuple[str, ...] = ("return_mean",)
    """metrics.jsonl keys drawn in learning_curve.png."""
    extra_summary: Optional[Callable[[Any], dict]] = None
    """state -> additional summary.json entries."""


def bind_data(chunk: Callable, data) -> Callable:
    """state -> chunk(state, data): a jitted chunk with its (traced, not constant-folded) data bound."""
    return lambda state: chunk(state, data)


def load_expert(cfg: Config, run_dir: Path):
    """(env, demos, expert transitions [M]); GridWorld demos are written to run_dir/demos.npz."""
    env = make_env(cfg)
    demos = expert_demos(cfg, env)
    if cfg.env == "gridworld":
        data.save(run_dir / "demos.npz", demos)
    return env, demos, data.to_transitions(demos)


def run_loop(cfg: Config, env, demos, harness: Harness) -> dict:
    """Trains (or resumes from run_dir/checkpoints) to cfg.train.iterations, evaluates and writes the files."""
    t = cfg.train
    check_schedule(cfg)
    key_init, key_eval = jax.random.split(jax.random.PRNGKey(cfg.seed))
    state, store, sink, wall0 = resume(cfg, jax.jit(harness.init)(key_init))  # op-by-op MJX resets are slow
    eval_fn = jax.jit(lambda s, k: evaluate.episode_returns(env, harness.act_fn(s, False), k, t.eval_episodes))
    progress, start, n_chunks = Progress(t.iterations, int(state.iteration)), time.time(), 0
    try:
        while int(state.iteration) < t.iterations:
            state, m = harness.chunk(state)
            n_chunks += 1
            it = int(state.iteration)
            returns = np.asarray(eval_fn(state, jax.random.fold_in(key_eval, it)))
            row = metrics_row(state, m, returns, wall0 + time.time() - start, reward_metrics(cfg, env, harness, state)[0])
            sink.write(row)
            progress.update(it, row)
            if n_chunks % t.checkpoint_every == 0 or it >= t.iterations:
                store.save(it, state, metrics={"return_mean": row["return_mean"]}, score=row["return_mean"])
    finally:
        store.close()
        sink.close()
    return finalize(cfg, env, demos, state, harness, sink.rows, key_eval)


def reward_metrics(cfg: Config, env, harness: Harness, state) -> tuple[dict, Optional[np.ndarray]]:
    """GridWorld with a learned reward: ({reward_pearson, reward_epic}, learned [S, A]); otherwise ({}, None)."""
    if cfg.env != "gridworld" or harness.learned_reward is None:
        return {}, None
    learned = np.asarray(harness.learned_reward(state), np.float64)
    return evaluate.reward_recovery(env.reward_map.reshape(-1), learned, cfg.train.gamma), learned


def finalize(cfg: Config, env, demos, state, harness: Harness, rows: list, key_eval) -> dict:
    """Final evaluation (stochastic and mean action), plots and summary.json; returns the summary."""
    t, run_dir = cfg.train, Path(cfg.run_dir)
    k_ref, k_sto, k_det = jax.random.split(jax.random.fold_in(key_eval, 10**6), 3)
    expert_ret, random_ret = reference_returns(cfg, env, demos, k_ref)
    ret = {det: np.asarray(jax.jit(lambda k, det=det: evaluate.episode_returns(
        env, harness.act_fn(state, det), k, t.eval_episodes))(k)) for det, k in ((False, k_sto), (True, k_det))}
    norm = lambda r: float((r - random_ret) / (expert_ret - random_ret))
    summary = {
        "env": cfg.env, "algo": cfg.algo, "reward_input": cfg.reward_input, "seed": cfg.seed,
        "iterations": int(state.iteration), "env_steps": int(state.env_steps),
        "wall_s": rows[-1]["wall_s"] if rows else 0.0,
        "return_mean": float(ret[False].mean()), "return_std": float(ret[False].std()),
        "return_mean_action": float(ret[True].mean()),
        "expert_return": expert_ret, "random_return": random_ret,
        "normalized_return": norm(ret[False].mean()), "normalized_return_mean_action": norm(ret[True].mean()),
        "state_digest": ckpt.state_digest(state),
    }
    if harness.extra_summary is not None:
        summary.update(harness.extra_summary(state))
    keys = harness.curve_keys[:1] + (("reward_pearson",) if harness.learned_reward else ()) + harness.curve_keys[1:]
    plots.learning_curve(rows, run_dir / "learning_curve.png", keys=keys)
    recovery, learned = reward_metrics(cfg, env, harness, state)
    summary.update(recovery)
    if learned is not None:
        plots.reward_heatmaps(env.reward_map, learned.mean(1).reshape(env.reward_map.shape),
                              run_dir / "reward_heatmaps.png", title=f"{harness.title} seed {cfg.seed}")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def start(cfg: Config):
    """Common set-up of a runner (cfg taken as given): (cfg, env, demos, expert transitions); writes config.json."""
    if cfg.run_dir is None:
        cfg = dataclasses.replace(cfg, run_dir=f"runs/{cfg.env}-{cfg.algo}-s{cfg.seed}")
    run_dir = prepare_run_dir(cfg)
    env, demos, expert = load_expert(cfg, run_dir)
    return cfg, env, demos, expert
