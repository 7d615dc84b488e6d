"""What a run trains on: the env of a config, its evaluation env, the expert demonstrations and reference returns.

Shared by every algorithm (runner, baselines, sweep); no training here.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import json
from pathlib import Path

import jax
import numpy as np

from envs import registry
from mairl_jax import data
from mairl_jax.run import evaluate
from mairl_jax.config import Config
from mairl_jax.data.format import Demonstrations

# The shipped demonstrations are package data of mairl_jax.data (found by a non-editable install too).
EXPERTS_DIR = Path(str(importlib.resources.files("mairl_jax.data") / "experts"))


# Every option a run can give an env factory: the env takes those its registration names (EnvInfo.options).
RUN_OPTIONS = {
    "reward_map": lambda cfg: cfg.reward_map,
    "episode_length": lambda cfg: cfg.demo_steps,  # the env's episode length is the run's (GridWorld)
    "gamma": lambda cfg: cfg.train.gamma,  # the discount of the env's built-in soft-optimal expert
    "backend": lambda cfg: physics_backend(cfg),
    "differentiable": lambda cfg: cfg.train.gradient == "sim",
}


def make_env(cfg: Config):
    """The env of a config, built with the run options its registration names."""
    options = registry.info(cfg.env).options
    return registry.make(cfg.env, **{name: RUN_OPTIONS[name](cfg) for name in options})


def make_eval_env(cfg: Config, env):
    """The env policies are scored on: `env` itself, except in `sim` mode, whose differentiable env runs MJX with
    one solver iteration; the demos and the expert's return come from the env's normal solver, so evaluate there."""
    if cfg.train.gradient != "sim":
        return env
    return make_env(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, gradient="model")))


def physics_backend(cfg: Config) -> str:
    """cfg.backend, with `auto` resolved: native MuJoCo on a CPU unless the sim gradient mode needs MJX."""
    if cfg.backend != "auto":
        return cfg.backend
    return "mjx" if cfg.train.gradient == "sim" or jax.default_backend() != "cpu" else "native"


def generates_demos(cfg: Config, env) -> bool:
    """No --demos and the env has a built-in expert (GridWorld, pointmass): its demonstrations are generated."""
    return cfg.demos is None and hasattr(env, "generate_demos")


def expert_demos(cfg: Config, env) -> Demonstrations:
    """Demonstrations: cfg.demos if given, else the env's built-in expert's (seeded), else the shipped file."""
    spec = env.spec
    if generates_demos(cfg, env):
        return data.from_expert(env.generate_demos(cfg.demo_seed, cfg.demo_episodes))
    path = cfg.demos or EXPERTS_DIR / f"{cfg.env}.npz"
    if cfg.demos is None and not path.exists():
        raise ValueError(f"no demonstrations for {cfg.env} at {path}: run `make expert ENV={cfg.env}` "
                         "(GPU recommended) or pass --demos FILE")
    demos = data.load(path, obs_dim=spec.obs_dim, act_dim=spec.act_dim, env=cfg.env, discrete=spec.discrete)
    if demos.num_episodes > cfg.demo_episodes:
        demos = data.from_episodes(demos.env, [(*demos.episode(i), bool(demos.terminated[i]))
                                               for i in range(cfg.demo_episodes)])
    return demos


def load_expert(cfg: Config, out_dir: Path | None):
    """(env, demos, expert transitions [M]); generated demos are also written to out_dir/demos.npz."""
    env = make_env(cfg)
    demos = expert_demos(cfg, env)
    if generates_demos(cfg, env) and out_dir is not None:
        data.save(Path(out_dir) / "demos.npz", demos)
    return env, demos, expert_transitions(cfg, env, demos)


def expert_transitions(cfg: Config, env, demos: Demonstrations) -> data.ExpertTransitions:
    """demos' (s, a, s', term) rows [M]. With Bernoulli policy dimensions (policy.binary_actions `env`) the env's
    binary actions become the +-1 the policy emits: the env reads only their sign (the expert's action is the
    same), and D and F must not tell the expert apart by a magnitude the policy cannot produce."""
    expert = data.to_transitions(demos)
    binary = list(env.spec.binary_actions) if cfg.policy.binary_actions == "env" and not env.spec.discrete else []
    if not binary:
        return expert
    signs = np.where(np.asarray(expert.act)[:, binary] > 0, 1.0, -1.0).astype(np.float32)
    return dataclasses.replace(expert, act=expert.act.at[:, binary].set(signs))


def reference_returns(cfg: Config, env, demos: Demonstrations, key) -> tuple[float, float]:
    """(expert_return, random_return): the env's built-in expert on the policy's evaluator, else from the expert's
    meta file (MuJoCo), else the demonstrations' own returns."""
    meta = EXPERTS_DIR / f"{cfg.env}_meta.json"
    if meta.exists() and not hasattr(env, "expert_act_fn"):  # no episodes to run (on an accelerator ~T x 21 ms)
        m = json.loads(meta.read_text())  # written by experiments/train_expert{,_cpu}.py
        return float(m["expert_return"]["mean"]), float(m["random_return"]["mean"])
    rand = float(np.mean(evaluate.random_returns(env, key, cfg.train.eval_episodes)))
    if hasattr(env, "expert_act_fn"):
        return float(np.mean(evaluate.episode_returns(env, env.expert_act_fn(), key, cfg.train.eval_episodes))), rand
    return float(np.mean(demos.returns())), rand
