"""What the two engines of the brax envs share: envs/brax_envs.py (BraxEnv on MJX and brax's other pipelines)
and envs/native_mujoco.py (NativeEnv on MuJoCo's C engine). Neither imports the other's internals; both import
this. envs/engines.py picks the engine of a name (`make(name, backend)`).

- SUPPORTED, BACKENDS, FACTORY_BACKENDS: the env names and the engines that build them.
- VARIANTS, scale_masses: the changed-dynamics variants (heavier bodies) and how both engines get them.
- canonical: the dtype fix that gives reset and step states identical pytree types.
- to_html / save_html: brax's web viewer for a rollout of either engine (it reads only the bodies' transforms).

Everything brax / mujoco is imported inside the functions, so importing this module costs nothing.
"""
from __future__ import annotations

import copy
import warnings
from types import SimpleNamespace
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import EnvState

# brax's locomotion / control envs that build and step on mjx (brax 0.14; swimmer has no mjx backend). The
# shipped demonstrations and the tuned presets exist for halfcheetah and ant only.
SUPPORTED = ("halfcheetah", "ant", "hopper", "walker2d", "humanoid", "humanoidstandup", "reacher",
             "inverted_pendulum", "inverted_double_pendulum", "pusher")
BACKENDS = ("mjx", "generalized", "positional", "spring")
# ((body name, mass factor), ...): the changed-dynamics option of both backends (scale_masses).
MassScale = tuple[tuple[str, float], ...]
# Changed-dynamics variants (reward transfer, experiments/transfer_continuous.py): registered name -> (brax env,
# mass_scale). halfcheetah_heavy: the torso twice as heavy (6.25 -> 12.5 kg; total 14 -> 20.25 kg).
VARIANTS = {"halfcheetah_heavy": ("halfcheetah", (("torso", 2.0),))}
# What the registered factories take: BACKENDS (BraxEnv) plus 'native' (envs.native_mujoco.NativeEnv: the same
# brax env on MuJoCo's C engine through jax.pure_callback; no gradients).
FACTORY_BACKENDS = BACKENDS + ("native",)


def scale_masses(sys, mass_scale: MassScale):
    """The brax System `sys` with each named body's mass AND inertia multiplied by its factor (a denser link of
    the same shape), rebuilt from the changed MjModel so that every derived constant agrees.

    The MjModel copy gets mj_setConst (subtree masses, inverse weights, ...), then brax.io.mjcf.load_model builds
    the System from it; the solver options (`opt`, which brax envs change with tree_replace on the System only)
    are carried over. System.mj_model is the changed model, so the native backend (envs.native_mujoco.native_model
    copies it) steps the same changed physics as MJX."""
    import mujoco
    from brax.io import mjcf

    m = copy.copy(sys.mj_model)  # MjModel's copy is deep
    for body, factor in mass_scale:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        if i < 0:
            raise ValueError(f"mass_scale: no body '{body}' in the model")
        if not factor > 0:
            raise ValueError(f"mass_scale: factor of '{body}' must be > 0, got {factor}")
        m.body_mass[i] *= factor
        m.body_inertia[i] *= factor
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return mjcf.load_model(m).replace(opt=sys.opt)


def canonical(bstate):
    """Fix dtypes of the brax State's scalars so that reset and step states have identical pytree types."""
    return bstate.replace(
        reward=jnp.asarray(bstate.reward, jnp.float32),
        done=jnp.asarray(bstate.done, jnp.float32),
        metrics={k: jnp.asarray(v, jnp.float32) for k, v in bstate.metrics.items()},
    )


def wrap_state(key: jax.Array, bstate) -> EnvState:
    """The project's EnvState (t = 0) of a fresh brax State."""
    return EnvState(obs=bstate.obs.astype(jnp.float32), t=jnp.zeros((), jnp.int32), key=key, inner=canonical(bstate))


# --------------------------------------------------------------------------------------------------
def _unwrap_x(s):
    """EnvState | brax State | pipeline state | anything with .x -> its x (the body transforms)."""
    if isinstance(s, EnvState):
        s = s.inner
    return getattr(s, "pipeline_state", s).x


def _pipeline_states(states) -> list:
    """list of EnvState | brax State | pipeline state, or one such pytree stacked on a leading time axis ->
    list of objects with an unbatched numpy `x` (all that brax's viewer reads)."""
    if isinstance(states, (list, tuple)):
        return [SimpleNamespace(x=jax.device_get(_unwrap_x(s))) for s in states]
    x = jax.device_get(_unwrap_x(states))  # only the transforms leave the device
    length = x.pos.shape[0]
    return [SimpleNamespace(x=jax.tree_util.tree_map(lambda a, i=i: a[i], x)) for i in range(length)]


def to_html(env, states: Sequence[Any] | Any, height: int = 480) -> str | None:
    """HTML of a rollout for brax's web viewer, or None (with a warning) if rendering fails.

    env: a BraxEnv or NativeEnv (its brax System `sys`). states: a list of unbatched EnvState (or brax State /
    pipeline state / anything with a brax Transform `x`), or one such pytree stacked along a leading time axis
    [T, ...] (pick one env of a batch first). The viewer loads its JS from a CDN."""
    try:
        from brax.io import html

        pipeline_states = _pipeline_states(states)
        for s in pipeline_states:
            if np.ndim(s.x.pos) != 2:
                raise ValueError(f"expected unbatched states (x.pos [nbody, 3]), got {np.shape(s.x.pos)}")
        return html.render(env.sys, pipeline_states, height=height)
    except Exception as e:  # rendering is a convenience: never kill a run for it
        warnings.warn(f"brax html rendering failed ({type(e).__name__}: {e}); no rollout.html")
        return None


def save_html(path: str, env, states) -> bool:
    """Writes to_html(env, states) to path; returns False (nothing written) if rendering failed."""
    text = to_html(env, states)
    if text is None:
        return False
    with open(path, "w") as f:
        f.write(text)
    return True
