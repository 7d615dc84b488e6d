"""MAIRL as a `loop.Harness`, and `run(cfg)`: set-up, then the shared host loop (`loop.train`).

Writes into the run directory: config.json, metrics.jsonl, checkpoints/, tensorboard/, demos.npz (GridWorld),
learning_curve.png, reward_heatmaps.png (GridWorld), rollout.html (brax envs), summary.json.
"""
from __future__ import annotations

import dataclasses

import jax

from mairl_jax.run import evaluate
from mairl_jax.config import Config
from mairl_jax.run.inputs import expert_demos, load_expert, make_eval_env
from mairl_jax.run.logging import JsonlSink
from mairl_jax.run.loop import Harness, Program, check_schedule, finalize as _finalize, train
from mairl_jax.store.rundir import prepare_run_dir
from mairl_jax.core.trainer import Mairl

CURVE_KEYS = ("return_mean", "disc_loss", "dyn_loss", "model_err")


def trainer_harness(cfg: Config, algo: Mairl, expert, title: str, learns_reward: bool = True) -> Harness:
    """The Harness of a trainer.Mairl (MAIRL, and MGAIL with its discriminator swapped).

    init = jit(algo.init)(key, expert) and chunk = algo.make_chunk()(state, expert): the expert data are
    arguments of the programs (not constants); `program` gives the same pair unbound for the sweep's vmap.
    """
    init, chunk, spec = jax.jit(algo.init), algo.make_chunk(), algo.env.spec
    learned = None
    if learns_reward:  # the EMA of D's g on every one-hot (cell, action)
        learned = lambda s: evaluate.learned_state_reward(algo.disc, s.disc_ema, s.norm, spec.obs_dim, spec.act_dim)
    return Harness(
        title=title, init=lambda k: init(k, expert), chunk=lambda s: chunk(s, expert),
        act_fn=lambda s, det: evaluate.policy_act_fn(algo.policy, s.policy_params, s.norm, det),
        learned_reward=learned, curve_keys=CURVE_KEYS,
        extra_summary=lambda s: {"gradient": cfg.train.gradient, "nonfinite_updates": int(s.nonfinite)},
        nonfinite_streak=lambda s: s.nonfinite_streak, eval_env=make_eval_env(cfg, algo.env),
        program=Program(algo.init, chunk, expert, owner=algo))


def harness(cfg: Config, env, expert) -> Harness:
    """MAIRL's Harness; reward recovery from the EMA discriminator."""
    return trainer_harness(cfg, Mairl(cfg, env), expert, f"MAIRL({cfg.reward_input})")


_HARNESSES: dict = {}  # finalize's harness per (env, config but seed and run dir): one compile for all seeds


def finalize(cfg: Config, algo: Mairl, state, sink: JsonlSink, key_eval) -> dict:
    """loop.finalize of a MAIRL state (for experiments/bench_sweep.py; runs and sweeps call loop.finalize)."""
    key = (id(algo.env), dataclasses.replace(cfg, seed=0, run_dir=None))
    if key not in _HARNESSES:
        _HARNESSES[key] = (algo.env, trainer_harness(cfg, algo, None, f"MAIRL({cfg.reward_input})"))
    return _finalize(cfg, algo.env, expert_demos(cfg, algo.env), state, _HARNESSES[key][1], sink.rows, key_eval)


def run(cfg: Config) -> dict:
    """Trains (or resumes) the run of cfg to cfg.train.iterations, evaluates, writes files. Returns the summary."""
    check_schedule(cfg)
    run_dir = prepare_run_dir(cfg)
    if cfg.train.float64:
        jax.config.update("jax_enable_x64", True)
    env, demos, expert = load_expert(cfg, run_dir)
    return train(cfg, env, demos, harness(cfg, env, expert))
