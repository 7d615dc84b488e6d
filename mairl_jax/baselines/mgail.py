"""MGAIL: the core's model-gradient policy update with a plain GAIL discriminator (algo `mgail`).

`Mgail` is the core trainer (`trainer.Mairl`: collection, ring buffer, K_F model updates, pathwise policy
gradient through the learned dynamics in `train.gradient` mode) with its discriminator swapped: D(s, a) is
the GAIL MLP of gail.py trained by BCE (no log pi in the logit), and the replayed reward is
f = -log(1 - D(s, a)) = softplus(logit), to which rollout.model_objective adds -alpha log pi
(alpha = train.entropy_weight). As for GAIL, D's output is no reward estimate: no reward recovery is reported.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import optax

from mairl_jax import buffer as rb
from mairl_jax import evaluate
from mairl_jax.baselines.dispatch import Harness, bind_data, run_loop, start
from mairl_jax.baselines.gail import GailDiscriminator, gail_loss
from mairl_jax.config import Config
from mairl_jax.data import sample as sample_expert
from mairl_jax.optim import guarded_step
from mairl_jax.state import TrainState
from mairl_jax.trainer import Mairl
from mairl_jax.types import Transitions

# MAIRL's GridWorld preset otherwise (64 envs x 20 steps, K_D = 5, K_F = 2). alpha = 0.15: the GAIL reward
# softplus(l) has half the slope of AIRL's l near D = 1/2; at alpha = 0.3 the policy stays too random (~0.78).
PRESETS = {
    ("mgail", "gridworld", "paper"): {"train": {"entropy_weight": 0.15, "iterations": 250}},
    ("mgail", "gridworld", "tiny"): {"train": {"entropy_weight": 0.15}},
}


@dataclasses.dataclass(frozen=True)
class Mgail(Mairl):
    """Mairl with the GAIL discriminator (see the module docstring)."""

    @property
    def disc(self) -> GailDiscriminator:
        return GailDiscriminator(self.cfg.disc)

    def update_disc(self, state: TrainState, key: jax.Array, expert: Transitions):
        """K_D GAIL BCE minibatch updates on B policy (recent buffer rows) + B expert transitions."""
        cfg, tx = self.cfg.disc, self.optimizers()[1]

        def one(carry, k):
            params, opt = carry
            k_pol, k_exp = jax.random.split(k)
            pol = rb.sample(state.buffer, k_pol, cfg.batch, cfg.recent_iters * self.cfg.train.horizon)
            exp = sample_expert(k_exp, expert, cfg.batch)
            loss_fn = functools.partial(gail_loss, disc=self.disc, norm=state.norm, pol=pol, exp=exp)
            (_, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
            params, opt, _ = guarded_step(tx, params, opt, grads)
            return (params, opt), m

        keys = jax.random.split(key, cfg.updates_per_iter)
        (params, opt), m = jax.lax.scan(one, (state.disc_params, state.disc_opt), keys)
        ema = optax.incremental_update(params, state.disc_ema, cfg.ema)
        return state.replace(disc_params=params, disc_opt=opt, disc_ema=ema), jax.tree.map(jnp.mean, m)


def harness(cfg: Config, env, expert: Transitions) -> Harness:
    algo = Mgail(cfg, env)
    return Harness(
        title="MGAIL", init=lambda k: algo.init(k, expert), chunk=bind_data(algo.make_chunk(), expert),
        act_fn=lambda s, det: evaluate.policy_act_fn(algo.policy, s.policy_params, s.norm, det),
        curve_keys=("return_mean", "disc_loss", "dyn_loss", "model_err"),
        extra_summary=lambda s: {"gradient": cfg.train.gradient, "nonfinite_updates": int(s.nonfinite)})


def run(cfg: Config) -> dict:
    """Trains MGAIL and writes the run directory. Returns the summary."""
    cfg, env, demos, expert = start(cfg)
    return run_loop(cfg, env, demos, harness(cfg, env, expert))
