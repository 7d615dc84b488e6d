"""`ur5_grasp`: ur5_reach's arm with a suction cup and an object on the table (the paper's grasping task).

- Action a [7]: a[:6] move the joints exactly as in ur5_reach; a[6] > 0 turns the suction on (off otherwise).
- Reset: arm at ur5.Q_START; one object, its shape drawn uniformly from (sphere d 5 cm, box 5 cm, cylinder
  d 5 cm x 7 cm), standing on the table (z = 0) at x ~ U[0.25, 0.55], y ~ U[-0.25, 0.25]; suction off.
- Suction (a kinematic attach, no contacts): while suction is on, the object attaches when the fingertip
  (the cup's mouth) is within TOUCH = 2 cm of the centre of the object's top face, and from then on moves
  rigidly with the fingertip (translation only: the offset of the moment of attachment). Turning the suction
  off releases it: it drops straight onto the table (z = 0, same x, y). The attached object cannot go below the
  table. Chosen over a weld equality toggled in mjx.Data (the native engine's state would need the toggle too)
  and over an adhesion actuator (needs contacts, which MJX pays for on every step): the object's state is three
  numbers in `info`, the physics stays contact-free, and every operation is a `where` of smooth functions of
  the joint angles, so gradients through the step are finite.
- Observation [21]: q [6], qd [6], object top - fingertip [3], object height above the table [1], suction
  on [1], attached [1], shape one-hot [3].
- Success: object lifted >= LIFT_SUCCESS = 5 cm above the table (its bottom) at the end of the episode. The
  true reward is that indicator on the last step (so an episode's return is its success), as in ur5_reach.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs import ur5
from envs import ur5_kinematics as kin
from envs.ur5_reach import ArmEnv, place_markers

SHAPES = ("object_sphere", "object_box", "object_cylinder")
HEIGHTS = np.array([0.05, 0.05, 0.07], np.float32)  # object heights (the model's geoms; body origin = bottom)
OBJ_LO = np.array([0.25, -0.25], np.float32)
OBJ_HI = np.array([0.55, 0.25], np.float32)
TOUCH = 0.02
LIFT_SUCCESS = 0.05
PARK = np.array([0.0, 0.0, -1.0], np.float32)  # where the unused shapes' markers wait (under the table)
OBS_TO_TOP = slice(12, 15)
OBS_HEIGHT, OBS_SUCTION, OBS_ATTACHED = 15, 16, 17
OBS_SHAPE = slice(18, 21)


def object_update(tip, suction, obj, attached, offset, shape):
    """The suction step: (obj [3], attached [], offset [3]) after a step ending with the fingertip at tip [3]."""
    top = obj + jnp.array([0.0, 0.0, 1.0]) * jnp.asarray(HEIGHTS)[shape]
    touching = jnp.sum((tip - top) ** 2) < TOUCH**2
    now = jnp.logical_and(suction, jnp.logical_or(attached > 0, touching))
    offset = jnp.where(jnp.logical_and(now, attached == 0), obj - tip, offset)
    held = tip + offset
    held = held.at[2].set(jnp.maximum(held[2], 0.0))
    dropped = obj.at[2].set(0.0)
    return jnp.where(now, held, dropped), now.astype(jnp.float32), offset


class Ur5Grasp(ArmEnv):
    """The `ur5_grasp` brax env (see the module docstring)."""

    binary_actions = (6,)  # the suction command: EnvSpec.binary_actions, a Bernoulli action of the policy

    @property
    def action_size(self) -> int:
        return 7

    def reset(self, rng: jax.Array) -> State:
        """New episode: arm at Q_START, a random object on the table; brax State with obs [21]."""
        key_xy, key_shape = jax.random.split(rng)
        xy = jax.random.uniform(key_xy, (2,), jnp.float32, jnp.asarray(OBJ_LO), jnp.asarray(OBJ_HI))
        info = {"obj": jnp.concatenate([xy, jnp.zeros(1)]), "shape": jax.random.randint(key_shape, (), 0, 3),
                "attached": jnp.zeros(()), "offset": jnp.zeros(3), "suction": jnp.zeros(()),
                "steps": jnp.zeros((), jnp.int32)}
        return self._state(self.arm_reset(), info, jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step of action [7]."""
        info = dict(state.info)
        ps = self.arm_step(state.pipeline_state, action)
        suction = action[6] > 0
        info["obj"], info["attached"], info["offset"] = object_update(
            kin.fingertip_pos(ps.q), suction, info["obj"], info["attached"], info["offset"], info["shape"])
        info["suction"] = suction.astype(jnp.float32)
        info["steps"], last = self.count_step(info)
        return self._state(ps, info, last)

    def _state(self, ps, info: dict, last: jax.Array) -> State:
        ids = [self.body_id[n] for n in SHAPES] + [self.body_id["target"]]
        shown = jnp.arange(3) == info["shape"]
        marks = jnp.where(shown[:, None], info["obj"][None], jnp.asarray(PARK)[None])
        ps = place_markers(ps, ids, jnp.concatenate([marks, jnp.asarray(PARK)[None]]))
        top = info["obj"] + jnp.array([0.0, 0.0, 1.0]) * jnp.asarray(HEIGHTS)[info["shape"]]
        height = info["obj"][2]
        success = (height >= LIFT_SUCCESS).astype(jnp.float32)
        obs = jnp.concatenate([ps.q, ps.qd, top - kin.fingertip_pos(ps.q), height[None], info["suction"][None],
                               info["attached"][None], jax.nn.one_hot(info["shape"], 3)]).astype(jnp.float32)
        return State(pipeline_state=ps, obs=obs, reward=(last * success).astype(jnp.float32),
                     done=jnp.zeros((), jnp.float32), info=info, metrics={"success": success, "height": height})
