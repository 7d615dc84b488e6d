"""Explicit env registry: name -> factory(**kwargs) -> Env, and what an env can do before it is built (`info`).

Every built-in env is listed here (`_builtin`), and nothing registers itself on import. Importing this module
imports the env modules (jax and numpy only): brax and mujoco are imported only when a brax / UR5 env is made.
`register` adds an env of one's own.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable

from envs import engines, gridworld, pointmass, ur5
from envs.brax_base import SUPPORTED, VARIANTS

_FACTORIES: dict[str, Callable] = {}
_INFO: dict[str, "EnvInfo"] = {}


@dataclasses.dataclass(frozen=True)
class EnvInfo:
    """What a run needs to know of an env without building it (building a brax env takes seconds)."""

    family: str = "continuous"
    """Preset family (config.preset_config and the baselines' presets): 'gridworld' or 'continuous'."""
    options: tuple[str, ...] = ("backend", "differentiable")
    """The run options its factory takes (mairl_jax.run.inputs.make_env passes exactly these from the config)."""
    tabular: bool = False
    """The tabular IRL baselines (maxent_irl, lp_irl) can solve it (its module has the transition table)."""


def register(name: str, factory: Callable, **info) -> None:
    """Register an env factory under `name`; `info`: EnvInfo fields (defaults: a continuous env)."""
    _FACTORIES[name] = factory
    _INFO[name] = EnvInfo(**info)


def info(name: str) -> EnvInfo:
    """The EnvInfo of registered env `name`; unknown names raise a one-line ValueError."""
    if name not in _INFO:
        raise ValueError(f"unknown env '{name}'; known: {', '.join(sorted(_FACTORIES))}")
    return _INFO[name]


def names() -> list[str]:
    """All registered env names, sorted."""
    return sorted(_FACTORIES)


def make(name: str, **kwargs):
    """Build the env registered as `name`; unknown names raise a one-line ValueError."""
    info(name)  # unknown names raise
    return _FACTORIES[name](**kwargs)


def _builtin() -> None:
    """The project's envs: GridWorld, PointMass, brax's envs (SUPPORTED), their changed-dynamics VARIANTS and
    the UR5 tasks; the last three on the engine of the `backend` option (envs.engines.make)."""
    register("gridworld", gridworld.make_gridworld, family="gridworld",
             options=("reward_map", "episode_length", "gamma"), tabular=True)
    register("pointmass", pointmass.make)
    for name in (*SUPPORTED, *VARIANTS, *ur5.NAMES):
        register(name, functools.partial(engines.make, name))


_builtin()
