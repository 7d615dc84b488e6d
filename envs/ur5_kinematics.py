"""UR5 kinematics from its DH parameters (pure JAX): forward kinematics, the position Jacobian, and the damped
least-squares IK step that the scripted experts (experiments/ur5_expert.py) and the envs' start pose use.

Standard DH (Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)), the UR5's published values; the fingertip is the suction
cup's mouth, TOOL_LENGTH beyond the flange along the flange's z axis. envs/assets/ur5.xml is built from the same
table (tests/test_ur5.py checks the model's `fingertip` site against `fingertip_pos` within 1 mm).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
TOOL_LENGTH = 0.04  # suction cup: flange -> cup mouth (the fingertip site)


def _dh(q: jax.Array, d: float, a: float, alpha: float) -> jax.Array:
    """The 4x4 DH transform of one joint at angle q []."""
    c, s = jnp.cos(q), jnp.sin(q)
    ca, sa = np.cos(alpha), np.sin(alpha)
    z, o = jnp.zeros_like(q), jnp.ones_like(q)
    return jnp.stack([
        jnp.stack([c, -s * ca, s * sa, a * c]),
        jnp.stack([s, c * ca, -c * sa, a * s]),
        jnp.stack([z, z + sa, z + ca, z + d]),
        jnp.stack([z, z, z, o]),
    ])


def flange_pose(q: jax.Array) -> jax.Array:
    """Base -> flange transform [4, 4] of joint angles q [6] (unbatched; vmap for batches)."""
    t = jnp.eye(4, dtype=q.dtype)
    for i in range(6):
        t = t @ _dh(q[i], D[i], A[i], ALPHA[i])
    return t


def fingertip_pos(q: jax.Array) -> jax.Array:
    """Fingertip (cup mouth) position [..., 3] in the base frame from joint angles q [..., 6]."""
    q = jnp.asarray(q)
    if q.ndim > 1:
        return jax.vmap(fingertip_pos)(q.reshape(-1, 6)).reshape(*q.shape[:-1], 3)
    t = flange_pose(q)
    return t[:3, 3] + TOOL_LENGTH * t[:3, 2]


def tool_axis(q: jax.Array) -> jax.Array:
    """Unit vector [3] the cup points along (the flange's z) for joint angles q [6]."""
    return flange_pose(q)[:3, 2]


def ik_step(q: jax.Array, goal: jax.Array, posture: jax.Array, damping: float = 0.05,
            posture_gain: float = 0.1) -> jax.Array:
    """Damped least-squares joint step [6] moving fingertip_pos(q) toward goal [3] (q [6]), plus a null-space pull
    toward `posture` [6] that keeps the redundant joints away from their bounds."""
    jac = jax.jacfwd(fingertip_pos)(q)  # [3, 6]
    err = goal - fingertip_pos(q)
    jjt = jac @ jac.T + damping**2 * jnp.eye(3, dtype=q.dtype)
    pinv = jac.T @ jnp.linalg.inv(jjt)  # [6, 3]
    null = jnp.eye(6, dtype=q.dtype) - pinv @ jac
    return pinv @ err + posture_gain * null @ (posture - q)


def solve_ik(goal: np.ndarray, q_init: np.ndarray, iters: int = 200) -> np.ndarray:
    """Joint angles [6] whose fingertip is at goal [3] (iterated ik_step from q_init [6]; host-side)."""
    q = jnp.asarray(q_init, jnp.float32)
    step = jax.jit(lambda q: q + ik_step(q, jnp.asarray(goal, jnp.float32), jnp.asarray(q_init, jnp.float32)))
    for _ in range(iters):
        q = step(q)
    return np.asarray(q)
