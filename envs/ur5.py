"""UR5 reaching (`ur5_reach`) in MJX: the arm of envs/assets/ur5.xml, position-controlled joints, a random target.

The paper's Table III task rebuilt in simulation (envs/ur5_grasp.py adds the suction cup):

- Action a [6], clipped to [-1, 1]: the commanded joint-angle change is 0.3 a rad (so per-step changes are
  confined to [-0.3, 0.3] rad). The command q_cmd = clip(q + 0.3 a, Q_LO, Q_HI) (joint bounds against
  self-collision) goes to the joints' position servos for n_frames = 5 substeps of 0.01 s (0.05 s per step);
  a command whose fingertip (DH forward kinematics of q_cmd) lies outside the fingertip box BOX_LO..BOX_HI
  (0.5 m deep x 0.7 m wide x 0.4 m high, in front of the robot, 2 cm above the table to 42 cm) is refused: the
  joints are told to hold q instead.
- Reset: the arm at Q_START, at rest, fingertip at START (the middle of the box's right face, y = -0.35);
  target uniform in the box.
- Observation [15]: joint angles q [6], joint velocities qd [6], target - fingertip [3].
- Success: fingertip within SUCCESS_RADIUS = 5 cm of the target at the END of the episode (after the last
  step). The true reward is that success indicator on the episode's last step and 0 before it, so an
  episode's return IS its success (0 or 1) and every mean evaluation return of the project's harness is a
  success rate. `metrics['success']` reports the indicator on every step; `metrics['distance']` the distance.
- 100-step episodes (the paper's); never terminated.

Physics: no contacts (all geoms contype 0), gravity compensated, Euler with implicit joint damping, servo gains
critically damping each joint (a 0.3 rad command moves a joint ~0.2-0.27 rad within the step and leaves it
nearly at rest). `registry.make('ur5_reach', backend='mjx'|'native', differentiable=..., episode_length=100)`:
'mjx' -> envs.brax_envs.BraxEnv semantics (Ur5BraxEnv), 'native' -> envs.native_mujoco.NativeEnv on MuJoCo's C
engine (the env is a brax PipelineEnv registered with brax under the same name, so the native backend runs
its own reset/step code). The target's marker body is moved in the pipeline state's `x` for brax's html viewer.
"""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import ur5_kinematics as kin
from envs.registry import register

ASSET = Path(__file__).resolve().parent / "assets" / "ur5.xml"
MAX_DELTA = 0.3  # rad per step
BOX_LO = np.array([0.15, -0.35, 0.02], np.float32)
BOX_HI = np.array([0.65, 0.35, 0.42], np.float32)
BOX_TOL = 0.005  # a command may put the fingertip this far outside the box (the start lies ON its face)
START = np.array([0.40, -0.35, 0.22], np.float32)
# kin.solve_ik(START, posture [pi, -1.7, 1.7, -pi/2, -pi/2, 0]); tests/test_ur5.py checks it reaches START.
Q_START = np.array([2.25868, -1.33177, 1.69650, -1.65123, -1.75119, 0.0], np.float32)
Q_LO = np.array([0.5, -np.pi, 0.2, -3.5, -3.5, -np.pi], np.float32)
Q_HI = np.array([4.5, 0.0, 2.7, 0.5, 0.5, np.pi], np.float32)
SUCCESS_RADIUS = 0.05
NAMES = ("ur5_reach", "ur5_grasp")
EPISODE_LENGTH = 100
N_FRAMES = 5


def command(q: jax.Array, action: jax.Array) -> jax.Array:
    """Servo targets [6] for joint angles q [6] and action [>= 6] (see the module docstring)."""
    a = jnp.clip(action[:6], -1.0, 1.0)
    q_cmd = jnp.clip(q + MAX_DELTA * a, Q_LO, Q_HI)
    tip = kin.fingertip_pos(q_cmd)
    inside = jnp.all((tip >= BOX_LO - BOX_TOL) & (tip <= BOX_HI + BOX_TOL))
    return jnp.where(inside, q_cmd, q)


def sample_in_box(key: jax.Array, lo=BOX_LO, hi=BOX_HI) -> jax.Array:
    """A uniform point [3] of the box lo..hi."""
    return jax.random.uniform(key, (3,), jnp.float32, jnp.asarray(lo), jnp.asarray(hi))


def norm(x: jax.Array) -> jax.Array:
    """||x|| [] with a zero (finite) gradient at x = 0."""
    sq = jnp.sum(x * x)
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)


def success_from_obs(obs: jax.Array) -> jax.Array:
    """ur5_reach success [...] (float 0/1) of observations [..., 15] (the target - fingertip vector)."""
    return within(obs[..., 12:15])


def within(to_target: jax.Array, radius: float = SUCCESS_RADIUS) -> jax.Array:
    """1.0 where ||to_target [..., 3]|| < radius, else 0.0 (float32) [...]."""
    return (jnp.sum(to_target * to_target, axis=-1) < radius**2).astype(jnp.float32)


# --- the project's Env wrappers ------------------------------------------------------------------------------
def _brax_env_class():
    from envs.base import EnvSpec
    from envs.brax_envs import BraxEnv

    class Ur5BraxEnv(BraxEnv):
        """envs.brax_envs.BraxEnv around a UR5 brax env (BraxEnv itself only builds brax's named envs)."""

        def __init__(self, name: str, env, episode_length: int, differentiable: bool):
            if differentiable:
                env.sys = env.sys.tree_replace({"opt.iterations": 1})
            self._env, self.backend, self.reset_mode = env, "mjx", "cheap"
            obs_dim = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[0]
            self.spec = EnvSpec(name=name, obs_dim=int(obs_dim), act_dim=int(env.action_size), discrete=False,
                                episode_length=int(episode_length), differentiable=bool(differentiable),
                                binary_actions=tuple(getattr(env, "binary_actions", ())))

    return Ur5BraxEnv


def _brax_class(name: str):
    """The brax env class of a UR5 env name, registered with brax's registry (NativeEnv builds it by name)."""
    from brax import envs as brax_envs

    if name == "ur5_reach":
        from envs.ur5_reach import Ur5Reach as cls
    else:
        from envs.ur5_grasp import Ur5Grasp as cls
    brax_envs.register_environment(name, cls)
    return cls


def make(name: str, backend: str = "mjx", episode_length: int = EPISODE_LENGTH, differentiable: bool = False,
         **kw):
    """A UR5 env (name: ur5_reach | ur5_grasp) on MJX (`backend='mjx'`, BraxEnv semantics) or MuJoCo's C
    engine (`'native'`, envs.native_mujoco.NativeEnv); episode_length: time limit and success step."""
    if backend not in ("mjx", "native"):
        raise ValueError(f"{name}: backend must be 'mjx' or 'native', got '{backend}'")
    cls = _brax_class(name)
    kw.pop("reset_mode", None)  # the cheap MJX reset is always used
    if backend == "native":
        from envs.native_mujoco import NativeEnv

        return NativeEnv(name, episode_length=episode_length, differentiable=differentiable,
                         horizon=episode_length, **kw)
    return _brax_env_class()(name, cls(horizon=episode_length, **kw), episode_length, differentiable)


for _name in NAMES:
    register(_name, lambda _name=_name, **kw: make(_name, **kw))
