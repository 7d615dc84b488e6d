"""Explicit env registry: name -> factory(**kwargs) -> Env, and what an env can do before it is built (`info`)."""
from __future__ import annotations

import dataclasses
from typing import Callable

_FACTORIES: dict[str, Callable] = {}
_INFO: dict[str, "EnvInfo"] = {}


@dataclasses.dataclass(frozen=True)
class EnvInfo:
    """What a run needs to know of an env without building it (building a brax env takes seconds)."""

    family: str = "continuous"
    """Preset family (config.preset_config and the baselines' presets): 'gridworld' or 'continuous'."""
    options: tuple[str, ...] = ("backend", "differentiable")
    """The run options its factory takes (mairl_jax.inputs.make_env passes exactly these from the config)."""
    tabular: bool = False
    """The tabular IRL baselines (maxent_irl, lp_irl) can solve it (its module has the transition table)."""


def register(name: str, factory: Callable, **info) -> None:
    """Register an env factory under `name`; `info`: EnvInfo fields (defaults: a continuous env)."""
    _FACTORIES[name] = factory
    _INFO[name] = EnvInfo(**info)


def info(name: str) -> EnvInfo:
    """The EnvInfo of registered env `name`; unknown names raise a one-line ValueError."""
    _load_builtin(name)
    if name not in _INFO:
        raise ValueError(f"unknown env '{name}'; known: {', '.join(sorted(_FACTORIES))}")
    return _INFO[name]


def names() -> list[str]:
    """All registered env names, sorted."""
    _load_builtin()
    return sorted(_FACTORIES)


def make(name: str, **kwargs):
    """Build the env registered as `name`; unknown names raise a one-line ValueError."""
    info(name)  # loads the built-in envs; unknown names raise
    return _FACTORIES[name](**kwargs)


def _load_builtin(wanted: str | None = None) -> None:
    """Imports the built-in env modules (they register themselves); brax's only if `wanted` is not found before
    (so that GridWorld and pointmass users never import brax/mujoco)."""
    if "gridworld" not in _FACTORIES:
        from envs import gridworld  # noqa: F401  (registers itself)
    if "pointmass" not in _FACTORIES:
        from envs import pointmass  # noqa: F401
    if wanted in _FACTORIES:
        return
    if "halfcheetah" not in _FACTORIES:
        try:
            from envs import brax_envs  # noqa: F401
        except ImportError:
            pass
