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
nearly at rest). `registry.make('ur5_reach', backend='mjx'|'native', differentiable=..., episode_length=100)`
(envs/engines.py): 'mjx' -> envs.brax_envs.BraxEnv around the brax env, 'native' -> envs.native_mujoco.NativeEnv on
MuJoCo's C engine (the brax PipelineEnvs, envs/ur5_reach.py and envs/ur5_grasp.py, are registered with brax under
the same names, so the native backend runs their own reset/step code). This module holds the task's constants
and pure functions only (no brax). The target's marker body is moved in the pipeline state's `x` for brax's html
viewer.
"""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import ur5_kinematics as kin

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
