"""Explicit env registry: name -> factory(**kwargs) -> Env."""
from __future__ import annotations

from typing import Callable

_FACTORIES: dict[str, Callable] = {}


def register(name: str, factory: Callable) -> None:
    """Register an env factory under `name`."""
    _FACTORIES[name] = factory


def names() -> list[str]:
    """All registered env names, sorted."""
    _load_builtin()
    return sorted(_FACTORIES)


def make(name: str, **kwargs):
    """Build the env registered as `name`; unknown names raise a one-line ValueError."""
    _load_builtin()
    if name not in _FACTORIES:
        raise ValueError(f"unknown env '{name}'; known: {', '.join(sorted(_FACTORIES))}")
    return _FACTORIES[name](**kwargs)


def _load_builtin() -> None:
    # Imported lazily so that GridWorld users never import brax/mujoco.
    if "gridworld" not in _FACTORIES:
        from envs import gridworld  # noqa: F401  (registers itself)
    if "pointmass" not in _FACTORIES:
        from envs import pointmass  # noqa: F401
    if "halfcheetah" not in _FACTORIES:
        try:
            from envs import brax_envs  # noqa: F401
        except ImportError:
            pass
