"""MGAIL: the core's model-gradient policy update with a plain GAIL discriminator (algo `mgail`).

`Mgail` is the core trainer (`trainer.Mairl`: collection, ring buffer, K_F model updates, pathwise policy
gradient through the learned dynamics in `train.gradient` mode) with its discriminator swapped: D(s, a) is
the GAIL MLP of gail_discriminator.py trained by BCE (no log pi in the logit), and the replayed reward is
f = -log(1 - D(s, a)) = softplus(logit), to which rollout.model_objective adds -alpha log pi
(alpha = train.entropy_weight). As for GAIL, D's output is no reward estimate: no reward recovery is reported.
"""
from __future__ import annotations

import dataclasses
import functools

import jax

from mairl_jax.baselines.dispatch import Harness, run_loop, start
from mairl_jax.baselines.gail_discriminator import GailDiscriminator, gail_loss
from mairl_jax.config import Config
from mairl_jax.run.runner import trainer_harness
from mairl_jax.core.state import TrainState
from mairl_jax.core.trainer import Mairl
from mairl_jax.types import Transitions

# MAIRL's GridWorld preset otherwise (64 envs x 20 steps, K_D = 5, K_F = 2). alpha = 0.15: the GAIL reward
# softplus(l) has half the slope of AIRL's l near D = 1/2; at alpha = 0.3 the policy stays too random (~0.78).
PRESETS = {
    ("mgail", "gridworld", "paper"): {"train": {"entropy_weight": 0.15, "iterations": 250}},
    ("mgail", "gridworld", "tiny"): {"train": {"entropy_weight": 0.15}},
    ("mgail", "continuous", "*"): {"train": {"entropy_weight": 0.1}, "disc": {"gail_reward": "logit"}},  # as GAIL's
}


@dataclasses.dataclass(frozen=True)
class Mgail(Mairl):
    """Mairl with the GAIL discriminator (see the module docstring)."""

    @property
    def disc(self) -> GailDiscriminator:
        return GailDiscriminator(self.cfg.disc)

    def disc_loss_fn(self, state: TrainState, pol: Transitions, exp: Transitions):
        """The GAIL BCE on D(s, a); the rest of Mairl.update_disc (sampling, K_D steps, EMA) is shared."""
        return functools.partial(gail_loss, disc=self.disc, norm=state.norm, pol=pol, exp=exp)


def harness(cfg: Config, env, expert: Transitions) -> Harness:
    """MAIRL's trainer harness (non-finite halt, eval env, sweep program) without reward recovery."""
    algo = Mgail(cfg, env)
    h = trainer_harness(cfg, algo, expert, "MGAIL", learns_reward=False)
    return dataclasses.replace(h, init=jax.jit(lambda k: algo.init(k, expert)))  # the expert as constants, as before


def run(cfg: Config) -> dict:
    """Trains MGAIL and writes the run directory. Returns the summary."""
    cfg, env, demos, expert = start(cfg)
    return run_loop(cfg, env, demos, harness(cfg, env, expert))
