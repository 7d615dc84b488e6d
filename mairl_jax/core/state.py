"""The whole training state of MAIRL as one pytree (checkpointed as a unit)."""
from __future__ import annotations

from typing import Any

import jax
from flax import struct

from envs.base import EnvState
from mairl_jax.core.buffer import ReplayBuffer
from mairl_jax.nets.normalizer import Normalizer


@struct.dataclass
class TrainState:
    """Every network, optimiser state, the buffer, env states [N], normaliser, PRNG key and counters."""

    policy_params: Any
    policy_opt: Any
    disc_params: Any
    disc_opt: Any
    disc_ema: Any  # moving average of disc_params: the reported reward
    dyn_params: Any
    dyn_opt: Any
    buffer: ReplayBuffer
    env_state: EnvState
    norm: Normalizer
    key: jax.Array
    iteration: jax.Array  # [] int32, iterations done
    env_steps: jax.Array  # [] int32, env steps collected
    nonfinite: jax.Array  # [] int32, policy updates skipped as non-finite (total)
    nonfinite_streak: jax.Array  # [] int32, consecutive skipped policy updates
    critic_params: Any = None  # V of critic.kind td_lambda (None when off: checkpoints as before the critic)
    critic_opt: Any = None
