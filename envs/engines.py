"""`make(name, backend, **kw)`: a brax env (brax_base.SUPPORTED), a changed-dynamics variant (brax_base.VARIANTS)
or a UR5 env (ur5.NAMES) on the engine `backend` names; envs.registry's factory of each of these names.

- brax envs and variants: backend in brax_base.BACKENDS -> envs.brax_envs.BraxEnv(name, backend, **kw);
  'native' -> envs.native_mujoco.NativeEnv(name, **kw) (episode_length, sim_threads, brax env kwargs;
  differentiable=True is refused there: the 'sim' gradient mode needs MJX). A variant is its base env with the
  variant's mass_scale.
- UR5 (`ur5_reach`, `ur5_grasp`): 'mjx' -> BraxEnv around the brax PipelineEnv (envs/ur5_reach.py,
  envs/ur5_grasp.py), 'native' -> NativeEnv of the same PipelineEnv; episode_length is also the env's horizon
  (its success step). The UR5 PipelineEnvs are registered with brax's own registry under their names, so that
  NativeEnv (which builds brax envs by name) finds them.

Nothing of brax or mujoco is imported before an env is made.
"""
from __future__ import annotations

from envs import ur5
from envs.brax_base import VARIANTS
from envs.brax_envs import BraxEnv
from envs.native_mujoco import NativeEnv


def make(name: str, backend: str = "mjx", **kw):
    """The env `name` (a brax env, a VARIANTS name or a UR5 env) on engine `backend`; see the module docstring."""
    if name in ur5.NAMES:
        return make_ur5(name, backend, **kw)
    if name in VARIANTS:
        base, mass_scale = VARIANTS[name]
        return make(base, backend, mass_scale=mass_scale, **kw)
    if backend == "native":
        kw.pop("reset_mode", None)  # BraxEnv's reset cost option; the native env's resets are cheap anyway
        return NativeEnv(name, **kw)
    return BraxEnv(name, backend=backend, **kw)


def ur5_brax_class(name: str):
    """The brax PipelineEnv class of UR5 env `name`, registered with brax's env registry under that name."""
    from brax import envs as brax_envs

    if name == "ur5_reach":
        from envs.ur5_reach import Ur5Reach as cls
    elif name == "ur5_grasp":
        from envs.ur5_grasp import Ur5Grasp as cls
    else:
        raise ValueError(f"unknown UR5 env '{name}'; known: {', '.join(ur5.NAMES)}")
    brax_envs.register_environment(name, cls)
    return cls


def make_ur5(name: str, backend: str = "mjx", episode_length: int = ur5.EPISODE_LENGTH,
             differentiable: bool = False, **kw):
    """A UR5 env (name: ur5_reach | ur5_grasp) on MJX (`backend='mjx'`, BraxEnv semantics) or MuJoCo's C
    engine (`'native'`, NativeEnv); episode_length: time limit and success step; kw: the brax env's options."""
    if backend not in ("mjx", "native"):
        raise ValueError(f"{name}: backend must be 'mjx' or 'native', got '{backend}'")
    cls = ur5_brax_class(name)
    kw.pop("reset_mode", None)  # the cheap MJX reset is always used
    if backend == "native":
        return NativeEnv(name, episode_length=episode_length, differentiable=differentiable,
                         horizon=episode_length, **kw)
    return BraxEnv(name, backend="mjx", episode_length=episode_length, differentiable=differentiable,
                   reset_mode="cheap", env=cls(horizon=episode_length, **kw))
