"""MAIRL training: init(key, expert) -> TrainState; update(state, expert) -> (state, metrics); jitted chunks.

One iteration: collect T steps of N envs (no gradient) -> add to the ring buffer -> K_F model updates ->
K_D discriminator updates -> (critic.kind td_lambda) V fitted to the rollout's TD(lambda) targets of r_hat ->
the pathwise policy updates (after the warm-up). In `sim` mode the policy
gradient comes with the collection (a differentiable rollout through the simulator) and uses D before this
iteration's D update.
"""
from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import optax

from envs.base import Env
from mairl_jax.core import buffer as rb
from mairl_jax.core import cloning
from mairl_jax.core import diagnostics
from mairl_jax.nets import normalizer
from mairl_jax.config import Config
from mairl_jax.nets.critic import Critic, lambda_returns
from mairl_jax.data.demos import sample as sample_expert
from mairl_jax.nets.discriminator import AirlDiscriminator, batch_f, bce_loss, below_max_accuracy, disc_metrics, logit, rollout_rewards
from mairl_jax.nets.dynamics import DynamicsModel
from mairl_jax.core.optim import guarded_step
from mairl_jax.nets.policy import Policy
from mairl_jax.core.rollout import PathwiseSpec, collect, model_objective, network_fns, sim_objective, tabular_fns
from mairl_jax.core.state import TrainState
from mairl_jax.types import Rollout, Transitions

sg = jax.lax.stop_gradient


# Testing aid (tests/test_reliability.py): from this iteration on the policy gradient is NaN. An environment
# variable read when the update is traced, so it is in no user's config and no run record.
FAULT_ENV = "MAIRL_FAULT_NAN_GRAD_FROM"


def fault_nan_grad_from() -> int:
    """$MAIRL_FAULT_NAN_GRAD_FROM as an iteration (-1 = unset: no fault)."""
    value = os.environ.get(FAULT_ENV, "-1")
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{FAULT_ENV}={value!r} is not an integer iteration") from None


def airl_logits(disc_params, disc: AirlDiscriminator, policy: Policy, policy_params, norm, batch: Transitions):
    """D's logits f(s, a, s') - log pi(a | s) on transitions [B]: [B]."""
    return logit(batch_f(disc, disc_params, norm, batch), policy.log_prob(policy_params, norm.obs(batch.obs), batch.act))


def disc_loss(disc_params, disc: AirlDiscriminator, policy: Policy, policy_params, norm, pol: Transitions,
              exp: Transitions):
    """AIRL BCE on B policy [B] and B expert [B] transitions; log pi of both under the current policy (no grad)."""
    l_exp, l_pol = (airl_logits(disc_params, disc, policy, sg(policy_params), norm, b) for b in (exp, pol))
    loss = bce_loss(l_exp, l_pol)
    return loss, disc_metrics(loss, l_exp, l_pol)


@dataclasses.dataclass(frozen=True)
class Mairl:
    """The algorithm bound to a config and an env (static); data and state are arguments."""

    cfg: Config
    env: Env

    @property
    def policy(self) -> Policy:
        return Policy.for_env(self.cfg.policy, self.env)

    @property
    def disc(self) -> AirlDiscriminator:
        return AirlDiscriminator(self.cfg.disc, self.cfg.reward_input == "s", self.cfg.train.gamma)

    @property
    def dynamics(self) -> DynamicsModel:
        s = self.env.spec
        return DynamicsModel(self.cfg.dynamics, s.obs_dim, s.act_dim, s.discrete)

    @property
    def pathwise(self) -> PathwiseSpec:
        t = self.cfg.train
        imagined = t.gradient == "imagined"
        return PathwiseSpec(gamma=t.gamma, entropy_weight=t.entropy_weight, imagined=imagined,
                            truncation=t.imagined_horizon if imagined else t.truncation,
                            discount_restart=t.discount_restart)

    @property
    def critic(self) -> Critic | None:
        """The value function bootstrapped at the cuts (critic.kind td_lambda), or None (the paper's objective)."""
        return None if self.cfg.critic.kind == "none" else Critic(self.cfg.critic, self.cfg.train.gamma)

    def optimizers(self):
        """(policy, disc, dynamics) optax transformations."""
        c, t = self.cfg, self.cfg.train
        decay = lambda lr, kind, updates: optax.linear_schedule(lr, 0.0, max(1, updates)) if kind == "linear" else lr
        pol_lr = decay(c.policy.lr, c.policy.lr_decay, (t.iterations - t.warmup_iters) * c.policy.updates_per_iter)
        pol = optax.chain(optax.clip_by_global_norm(t.grad_clip), optax.adam(pol_lr))
        disc = optax.adam(decay(c.disc.lr, c.disc.lr_decay, t.iterations * c.disc.updates_per_iter))
        return pol, disc, optax.adam(c.dynamics.lr)

    def init(self, key: jax.Array, expert: Transitions) -> TrainState:
        """Fresh state from a PRNG key; expert [M] transitions give the normaliser."""
        s, t = self.env.spec, self.cfg.train
        k_norm = jax.random.fold_in(key, 7)  # its own stream: the other keys stay those of the expert-only init
        key, k_pol, k_disc, k_dyn, k_env = jax.random.split(key, 5)
        norm = self.normalizer(k_norm, expert)
        tx_pol, tx_disc, tx_dyn = self.optimizers()
        # the initial policy is the EXPERT's action marginal (its own std, not the floored one): see Policy.init
        pol_p = self.policy.init(k_pol, s.obs_dim, normalizer.fit(expert.obs, expert.act, expert.next_obs,
                                                                   enabled=not s.discrete), expert.act)
        disc_p = self.disc.init(k_disc, s.obs_dim, s.act_dim)
        dyn_p = self.dynamics.init(k_dyn)
        zero = jnp.int32(0)
        critic_p = None if self.critic is None else self.critic.init(jax.random.fold_in(key, 13), s.obs_dim)
        return TrainState(
            policy_params=pol_p, policy_opt=tx_pol.init(pol_p), disc_params=disc_p, disc_opt=tx_disc.init(disc_p),
            disc_ema=disc_p,
            dyn_params=dyn_p, dyn_opt=tx_dyn.init(dyn_p),
            buffer=rb.init(t.buffer_size, t.num_envs, s.obs_dim, s.act_dim),
            env_state=jax.vmap(self.env.reset)(jax.random.split(k_env, t.num_envs)),
            norm=norm, key=key, iteration=zero, env_steps=zero, nonfinite=zero, nonfinite_streak=zero,
            critic_params=critic_p, critic_opt=None if critic_p is None else self.critic.optimizer().init(critic_p),
        )

    def normalizer(self, key: jax.Array, expert: Transitions) -> normalizer.Normalizer:
        """The normaliser of D's, F's and the policy's inputs: expert statistics, their stds floored by those of
        N x T uniform-random-action transitions (train.norm_floor 'exploration', drawn with `key`; a separate
        stream, so the other init keys are those of the expert-only normaliser) or not ('none')."""
        s, t = self.env.spec, self.cfg.train
        if t.norm_floor == "none" or s.discrete:
            return normalizer.fit(expert.obs, expert.act, expert.next_obs, enabled=not s.discrete)
        return normalizer.fit_with_exploration(self.env, key, expert, t.num_envs, t.horizon)

    # --- the pieces of one iteration -------------------------------------------------------------------
    def update_dynamics(self, state: TrainState, key: jax.Array):
        """K_F minibatch updates of F on the buffer. Returns (state, metrics)."""
        dyn, cfg = self.dynamics, self.cfg.dynamics
        tx = self.optimizers()[2]

        def one(carry, k):
            params, opt = carry
            if cfg.kind == "gru":
                seq, done = rb.sample_sequences(state.buffer, k, cfg.batch, cfg.seq_len)
                loss_fn = lambda p: dyn.sequence_loss(p, seq, done, state.norm)
            else:
                batch = rb.sample(state.buffer, k, cfg.batch)
                loss_fn = lambda p: dyn.loss(p, batch, state.norm)
            (_, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
            params, opt, _ = guarded_step(tx, params, opt, grads)
            return (params, opt), {**m, "dyn_grad_norm": optax.global_norm(grads)}

        (params, opt), m = jax.lax.scan(one, (state.dyn_params, state.dyn_opt), jax.random.split(key, cfg.updates_per_iter))
        return state.replace(dyn_params=params, dyn_opt=opt), jax.tree.map(jnp.mean, m)

    def disc_loss_fn(self, state: TrainState, pol: Transitions, exp: Transitions):
        """disc_params -> (loss, metrics) on B policy and B expert transitions (the AIRL loss; MGAIL swaps it)."""
        return functools.partial(disc_loss, disc=self.disc, policy=self.policy, policy_params=state.policy_params,
                                 norm=state.norm, pol=pol, exp=exp)

    def update_disc(self, state: TrainState, key: jax.Array, expert: Transitions):
        """K_D minibatch updates of D on B policy + B expert transitions. Returns (state, metrics)."""
        cfg, tx = self.cfg.disc, self.optimizers()[1]

        def one(carry, k):
            params, opt = carry
            k_pol, k_exp, _ = jax.random.split(k, 3)  # 3: the streams of runs made when D's inputs could be noised
            pol = rb.sample(state.buffer, k_pol, cfg.batch, cfg.recent_iters * self.cfg.train.horizon)
            exp = sample_expert(k_exp, expert, cfg.batch)
            (_, m), grads = jax.value_and_grad(self.disc_loss_fn(state, pol, exp), has_aux=True)(params)
            gate = below_max_accuracy(m, cfg.max_accuracy)
            params, opt, _ = guarded_step(tx, params, opt, grads, gate)
            return (params, opt), {**m, "disc_grad_norm": optax.global_norm(grads),
                                   "disc_updated": gate.astype(jnp.float32)}

        (params, opt), m = jax.lax.scan(one, (state.disc_params, state.disc_opt), jax.random.split(key, cfg.updates_per_iter))
        ema = optax.incremental_update(params, state.disc_ema, cfg.ema)
        return state.replace(disc_params=params, disc_opt=opt, disc_ema=ema), jax.tree.map(jnp.mean, m)

    def replay_fns(self, state: TrainState, policy_params):
        """rollout.ReplayFns of the current networks (tabular ones for discrete envs), with the critic if on."""
        make_fns = tabular_fns if self.env.spec.discrete else network_fns
        fns = make_fns(policy_params, state.dyn_params, state.disc_params, state.norm, self.policy, self.dynamics,
                       self.disc)
        if self.critic is None:
            return fns
        critic, params, norm = self.critic, state.critic_params, state.norm
        if self.env.spec.discrete:  # multilinear in the one-hot cell, as the tabular networks
            table = critic.value(params, norm.obs(jnp.eye(self.env.spec.obs_dim)))
            return dataclasses.replace(fns, value=lambda s: s @ table)
        return dataclasses.replace(fns, value=lambda s: critic.value(params, norm.obs(s)))

    def update_critic(self, state: TrainState, rollout: Rollout):
        """Fits V to the TD(lambda) targets of r_hat (current D, the rollout's log pi) on rollout [T, N].
        Returns (state, metrics)."""
        t, critic, norm = self.cfg.train, self.critic, state.norm
        _, r_hat = rollout_rewards(self.disc, state.disc_params, norm, rollout, t.entropy_weight)
        next_v = critic.value(state.critic_params, norm.obs(rollout.next_obs))  # on one-hot cells: the replay's table
        done = jnp.maximum(rollout.term, rollout.trunc)
        targets = sg(lambda_returns(r_hat, next_v, rollout.term, done, t.gamma, self.cfg.critic.lam))
        flat = lambda x: x.reshape(-1, *x.shape[2:])
        params, opt, loss = critic.fit(state.critic_params, state.critic_opt, norm.obs(flat(rollout.obs)),
                                       flat(targets))
        return state.replace(critic_params=params, critic_opt=opt), {
            "critic_loss": loss, "critic_target": jnp.mean(targets), "critic_value": jnp.mean(next_v)}

    @property
    def uses_expert_batch(self) -> bool:
        """Whether the policy loss has expert-side terms (policy.bc_weight, policy.expert_term_weight)."""
        return self.cfg.policy.bc_weight > 0 or self.cfg.policy.expert_term_weight > 0

    def expert_side_loss(self, state: TrainState, policy_params, batch: Transitions):
        """The policy loss's terms on expert transitions [B], per step: bc_weight * NLL(a_E | s_E) +
        expert_term_weight * mean softplus(l_E), l_E = f - log pi(a_E | s_E) D's logit under the current D.
        softplus(l_E) = -log(1 - D(s_E, a_E)): the generator's non-saturating side of AIRL's game on expert data
        (D contains pi); its gradient is D_E * grad NLL, BC weighted by how surely D tells the expert apart.
        Returns (loss [], metrics)."""
        pc, m = self.cfg.policy, {}
        loss = jnp.float32(0.0)
        if pc.bc_weight > 0:
            nll, m = cloning.bc_loss(policy_params, self.policy, state.norm, batch)
            loss = loss + pc.bc_weight * nll
        if pc.expert_term_weight > 0:
            l_exp = airl_logits(state.disc_params, self.disc, self.policy, policy_params, state.norm, batch)
            term = jnp.mean(jax.nn.softplus(l_exp))
            loss, m = loss + pc.expert_term_weight * term, {**m, "expert_term": term}
        return loss, m

    def plus_expert_side(self, state: TrainState, policy_params, batch: Transitions | None, loss, metrics, steps: int):
        """(loss + steps * expert_side_loss of batch [B], metrics with its terms); unchanged when batch is None."""
        if batch is None:
            return loss, metrics
        side, m_side = self.expert_side_loss(state, policy_params, batch)
        return loss + steps * side, {**metrics, **m_side}

    def policy_grad(self, state: TrainState, rollout: Rollout, expert_batch: Transitions | None = None):
        """Gradient of -J (model / imagined modes) w.r.t. the policy, plus T * expert_side_loss of expert_batch [B]
        when given (T steps of J, so a weight of 1 counts like one step's reward). Returns (grads, metrics)."""
        carry0 = self.dynamics.initial_carry(rollout.obs.shape[1:2])

        def loss_fn(p):
            obj, m = model_objective(self.replay_fns(state, p), rollout, state.norm, carry0, self.pathwise)
            return self.plus_expert_side(state, p, expert_batch, -obj, m, rollout.obs.shape[0])

        (loss, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.policy_params)
        return grads, {**m, "policy_loss": loss}

    def apply_policy_grad(self, state: TrainState, grads):
        """Clipped Adam step after the warm-up; non-finite gradients are skipped and counted."""
        t = self.cfg.train
        fault_from = fault_nan_grad_from()
        if fault_from >= 0:
            poison = jnp.where(state.iteration >= fault_from, jnp.nan, 1.0)
            grads = jax.tree.map(lambda g: g * poison, grads)
        params, opt, finite = guarded_step(self.optimizers()[0], state.policy_params, state.policy_opt, grads)
        active = state.iteration >= t.warmup_iters
        pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)
        skipped = (active & ~finite).astype(jnp.int32)
        state = state.replace(policy_params=pick(params, state.policy_params), policy_opt=pick(opt, state.policy_opt),
                              nonfinite=state.nonfinite + skipped,
                              nonfinite_streak=jnp.where(skipped > 0, state.nonfinite_streak + 1, 0))
        return state, {"grad_norm": optax.global_norm(grads), "policy_updated": (active & finite).astype(jnp.float32)}

    def update_policy(self, state: TrainState, rollout: Rollout, expert: Transitions):
        """cfg.policy.updates_per_iter pathwise updates (model / imagined modes), each on its own share of the
        rollout's envs [T, N / U] (and, with expert-side terms, its own bc_batch expert transitions).
        Returns (state, metrics averaged over the updates)."""
        pc = self.cfg.policy
        u = pc.updates_per_iter
        shares = jax.tree.map(lambda x: jnp.swapaxes(x.reshape(x.shape[0], u, -1, *x.shape[2:]), 0, 1), rollout)
        # a key of its own (folded in, not split off) so that runs without the BC term keep their random streams
        bc_keys = jax.random.split(jax.random.fold_in(state.key, 0xBC), u)

        def one(state, xs):
            share, k = xs
            batch = sample_expert(k, expert, pc.bc_batch) if self.uses_expert_batch else None
            grads, m_pol = self.policy_grad(state, share, batch)
            state, m_apply = self.apply_policy_grad(state, grads)
            return state, {**m_pol, **m_apply}

        state, m = jax.lax.scan(one, state, (shares, bc_keys))
        m = jax.tree.map(jnp.mean, m)
        if pc.imagined_updates > 0:
            state, m_img = self.update_policy_imagined(state)
            m = {**m, **m_img}
        return state, m

    def imagined_segment(self, state: TrainState, key: jax.Array) -> Rollout:
        """A Rollout [H, B] whose only real content is B start states from the buffer (obs[0]) and fresh noise:
        with PathwiseSpec(imagined=True, truncation=H) model_objective unrolls it inside F from those states."""
        h, b = self.cfg.train.imagined_horizon, self.cfg.policy.imagined_batch
        k_start, k_eps = jax.random.split(key)
        start = rb.sample(state.buffer, k_start, b)
        tile = lambda x: jnp.broadcast_to(x, (h, *x.shape))
        zeros = jnp.zeros((h, b))
        return Rollout(obs=tile(start.obs), act=tile(start.act), eps=self.policy.noise(k_eps, (h, b)), logp=zeros,
                       next_obs=tile(start.next_obs), reward=zeros, term=zeros, trunc=zeros)

    def update_policy_imagined(self, state: TrainState):
        """policy.imagined_updates pathwise updates on imagined segments from buffer states (no env steps).
        Returns (state, {imagined_r_hat, imagined_grad_norm})."""
        t = self.cfg.train
        spec = dataclasses.replace(self.pathwise, imagined=True, truncation=t.imagined_horizon)
        carry0 = self.dynamics.initial_carry((self.cfg.policy.imagined_batch,))

        def one(state, k):
            seg = self.imagined_segment(state, k)
            loss_fn = lambda p: -model_objective(self.replay_fns(state, p), seg, state.norm, carry0, spec)[0]
            grads = jax.grad(loss_fn)(state.policy_params)
            state, m = self.apply_policy_grad(state, grads)
            return state, {"imagined_grad_norm": m["grad_norm"]}

        keys = jax.random.split(jax.random.fold_in(state.key, 0x1A6), self.cfg.policy.imagined_updates)
        state, m = jax.lax.scan(one, state, keys)
        return state, jax.tree.map(jnp.mean, m)

    def diagnostics(self, state: TrainState, rollout: Rollout) -> dict:
        """Reward tracking, policy entropy and F's 1-step / k-step errors on this iteration's rollout."""
        t = self.cfg.train
        k = t.truncation or min(10, t.horizon)
        return {**diagnostics.reward_tracking(self.disc, state.disc_params, state.norm, rollout, t.entropy_weight),
                **diagnostics.model_errors(self.dynamics, state.dyn_params, state.norm, rollout, k)}

    def update(self, state: TrainState, expert: Transitions):
        """One training iteration. Returns (state, metrics dict of scalars)."""
        t = self.cfg.train
        key, k_col, k_dyn, k_disc = jax.random.split(state.key, 4)
        if t.gradient == "sim":
            # the expert term (bc_weight is refused in sim mode) on expert transitions of a key of its own
            batch = sample_expert(jax.random.fold_in(k_col, 0xBC), expert, self.cfg.policy.bc_batch) \
                if self.uses_expert_batch else None

            def loss_fn(p):
                obj, (env_state, rollout, m) = sim_objective(p, state.disc_params, self.env, state.env_state, k_col,
                                                             t.horizon, state.norm, self.policy, self.disc,
                                                             self.pathwise)
                loss, m = self.plus_expert_side(state, p, batch, -obj, m, t.horizon)
                return loss, (env_state, rollout, m)
            (loss, (env_state, rollout, m_pol)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.policy_params)
            m_pol = {**m_pol, "policy_loss": loss}
        else:
            env_state, rollout = collect(self.env, self.policy, state.norm, state.policy_params, state.env_state,
                                         k_col, t.horizon)
        n_steps = rollout.reward.size
        state = state.replace(key=key, env_state=env_state, buffer=rb.add(state.buffer, rollout),
                              env_steps=state.env_steps + n_steps)
        state, m_dyn = self.update_dynamics(state, k_dyn)
        state, m_disc = self.update_disc(state, k_disc, expert)
        m_critic = {}
        if self.critic is not None:
            state, m_critic = self.update_critic(state, rollout)
        m_diag = self.diagnostics(state, rollout)
        if t.gradient == "sim":
            state, m_apply = self.apply_policy_grad(state, grads)
            m_pol = {**m_pol, **m_apply}
        else:
            state, m_pol = self.update_policy(state, rollout, expert)
        state = state.replace(iteration=state.iteration + 1)
        metrics = {**m_dyn, **m_disc, **m_critic, **m_pol, **m_diag, "true_reward": jnp.mean(rollout.reward),
                   "nonfinite": state.nonfinite, "nonfinite_streak": state.nonfinite_streak}
        return state, metrics

    def make_chunk(self):
        """jit(scan(update)) over cfg.train.iters_per_chunk iterations: (state, expert) -> (state, metrics [K])."""
        def chunk(state, expert):
            return jax.lax.scan(lambda s, _: self.update(s, expert), state, None, length=self.cfg.train.iters_per_chunk)
        return jax.jit(chunk)
