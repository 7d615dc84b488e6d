"""The brax PipelineEnvs behind `ur5_reach` (and the arm that `ur5_grasp` extends); see envs/ur5.py for the task.

Imported only when a UR5 env is made (it imports brax); registered with brax's env registry by envs/engines.py
so that envs.native_mujoco.NativeEnv can build it by name.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import PipelineEnv, State

from envs import ur5
from envs import ur5_kinematics as kin


def load_system():
    """The brax System of envs/assets/ur5.xml."""
    import mujoco
    from brax.io import mjcf

    return mjcf.load_model(mujoco.MjModel.from_xml_path(str(ur5.ASSET)))


def place_markers(ps, body_ids, positions):
    """Pipeline state with the marker bodies' x.pos set: body_ids (model body ids), positions [k, 3]."""
    rows = np.asarray(body_ids) - 1  # x has no world body
    return ps.replace(x=ps.x.replace(pos=ps.x.pos.at[rows].set(jnp.asarray(positions, ps.x.pos.dtype))))


class ArmEnv(PipelineEnv):
    """What reach and grasp share: the servoed arm, the fingertip box, the step counter, the marker bodies.

    horizon: the episode length (the step on which the success reward is paid; the project's wrapper gets the
    same number as its time limit)."""

    def __init__(self, horizon: int = ur5.EPISODE_LENGTH, backend: str = "mjx", **kw):
        if kw:
            raise ValueError(f"unknown UR5 env options: {', '.join(kw)}")
        super().__init__(load_system(), backend=backend, n_frames=ur5.N_FRAMES)
        self.horizon = int(horizon)
        model = self.sys.mj_model
        self.body_id = {model.body(i).name: i for i in range(model.nbody)}

    @property
    def action_size(self) -> int:
        return 6

    def arm_reset(self):
        """Pipeline state of the arm at rest at Q_START."""
        return self.pipeline_init(jnp.asarray(ur5.Q_START), jnp.zeros(6, jnp.float32))

    def arm_step(self, ps, action: jax.Array):
        """The pipeline state after one control step of `action` [>= 6] (its first 6 entries move the joints)."""
        return self.pipeline_step(ps, ur5.command(ps.q, action))

    def count_step(self, info: dict) -> tuple[jax.Array, jax.Array]:
        """(steps taken including this one [] int32, 1.0 if this step ends the episode)."""
        steps = info["steps"] + 1
        return steps, (steps >= self.horizon).astype(jnp.float32)


class Ur5Reach(ArmEnv):
    """The `ur5_reach` brax env (see envs/ur5.py)."""

    def reset(self, rng: jax.Array) -> State:
        """New episode: arm at Q_START, target uniform in the box; brax State with obs [15]."""
        target = ur5.sample_in_box(rng)
        ps = place_markers(self.arm_reset(), [self.body_id["target"]], target[None])
        info = {"target": target, "steps": jnp.zeros((), jnp.int32)}
        return self._state(ps, info, jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step of action [6]."""
        info = dict(state.info)
        ps = self.arm_step(state.pipeline_state, action)
        ps = place_markers(ps, [self.body_id["target"]], info["target"][None])
        info["steps"], last = self.count_step(info)
        return self._state(ps, info, last)

    def _state(self, ps, info: dict, last: jax.Array) -> State:
        to_target = info["target"] - kin.fingertip_pos(ps.q)
        success = ur5.within(to_target)
        obs = jnp.concatenate([ps.q, ps.qd, to_target]).astype(jnp.float32)
        return State(pipeline_state=ps, obs=obs, reward=(last * success).astype(jnp.float32),
                     done=jnp.zeros((), jnp.float32), info=info,
                     metrics={"success": success, "distance": ur5.norm(to_target)})
