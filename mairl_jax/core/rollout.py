"""lax.scan rollouts: real-env collection (no gradient) and the differentiable replays of the gradient modes.

`model` mode (MGAIL's trick): values from the real env, Jacobians from F:
    s_hat_{t+1} = F(s_hat_t, a_t) + stop_gradient(s_{t+1} - F(s_hat_t, a_t)),
so jax.grad through the scan is the SVG(inf) backward recursion, including dr/ds' (F_s + F_a pi_s).
`imagined` mode uses F's values too (s_hat_{t+1} = F(...), its value clipped to the expert range with the
gradient passed straight through), restarting from the
real state every H steps. `sim` mode differentiates through env.step itself.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from envs.base import Env, EnvState
from mairl_jax.nets.discriminator import AirlDiscriminator, generator_reward
from mairl_jax.nets.dynamics import DynamicsModel
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.nets.policy import Policy, gumbel_straight_through
from mairl_jax.types import Rollout

sg = jax.lax.stop_gradient


@dataclasses.dataclass(frozen=True)
class PathwiseSpec:
    """Static settings of a differentiable replay."""

    gamma: float
    entropy_weight: float
    truncation: int = 0  # cut the state gradient every k steps (0 = never)
    imagined: bool = False  # use F's values instead of the real next states
    discount_restart: str = "episode"  # gamma^k restarts at episode starts (`episode`) or at every cut too (`block`)


def collect(env: Env, policy: Policy, norm: Normalizer, policy_params, env_state: EnvState, key: jax.Array,
            horizon: int) -> tuple[EnvState, Rollout]:
    """T = horizon steps of N envs (env_state leaves [N, ...]) with the current policy. Returns ([N], [T, N])."""
    num_envs = env_state.obs.shape[0]

    def step(state, key_t):
        eps = policy.noise(key_t, (num_envs,))
        act, logp = policy.act(policy_params, norm.obs(state.obs), eps)
        new_state, out = jax.vmap(env.step)(state, act)
        tr = Rollout(obs=state.obs, act=act, eps=eps, logp=logp, next_obs=out.next_obs, reward=out.reward,
                     term=out.term, trunc=out.trunc)
        return new_state, tr

    return jax.lax.scan(step, env_state, jax.random.split(key, horizon))


def segment_flags(rollout: Rollout, truncation: int) -> tuple[jax.Array, jax.Array]:
    """(restart [T, N]: an episode starts at t; cut [T, N]: the state gradient is cut before step t)."""
    t, n = rollout.term.shape
    done = jnp.maximum(rollout.term, rollout.trunc)
    restart = jnp.concatenate([jnp.ones((1, n)), done[:-1]], 0) > 0
    periodic = (jnp.arange(t) % truncation == 0) if truncation > 0 else jnp.arange(t) == 0
    return restart, restart | periodic[:, None]


@dataclasses.dataclass(frozen=True)
class ReplayFns:
    """The three differentiable maps a replay needs, with parameters bound.

    act(s [N, do], eps [N, da]) -> (a [N, da], logp [N]) or (a, logp, objective logp [N]) (Policy.act_terms: the
    objective's -alpha log pi uses the third, D-side metrics the second); next(carry, s, a) -> (carry, s' [N, do]);
    f(s, a, s', term [N]) -> [N]; value(s) -> [N], the critic bootstrapped where the state gradient is cut
    (None: no bootstrap, the paper's objective). All take raw (unnormalised) states.
    """

    act: Callable
    next: Callable
    f: Callable
    value: Callable | None = None


def network_fns(policy_params, dyn_params, disc_params, norm: Normalizer, policy: Policy, dynamics: DynamicsModel,
                disc: AirlDiscriminator) -> ReplayFns:
    """The networks themselves (continuous envs)."""
    return ReplayFns(
        act=lambda s, eps: policy.act_terms(policy_params, norm.obs(s), eps),
        next=lambda c, s, a: dynamics.predict_next(dyn_params, c, s, a, norm),
        f=lambda s, a, s2, term: disc.f(disc_params, norm.obs(s), norm.act(a), norm.obs(s2), term),
    )


def tabular_fns(policy_params, dyn_params, disc_params, norm: Normalizer, policy: Policy, dynamics: DynamicsModel,
                disc: AirlDiscriminator) -> ReplayFns:
    """Discrete envs: the multilinear extension of each network over the one-hot corners.

    Each network is evaluated on every (cell, action) corner once; off the corners, values are mixtures,
    e.g. s'(x, y) = sum_{s,a} x_s y_a softmax(F(e_s, e_a)). At one-hot inputs the values equal the networks',
    while the derivatives become differences between cells (d s'/d y_a = F's next-cell distribution of action a)
    instead of the vanishing Jacobian of a saturated softmax.
    """
    n_s, n_a = dynamics.obs_dim, dynamics.act_dim
    cells, acts = jnp.eye(n_s), jnp.eye(n_a)
    pair_s = jnp.repeat(cells, n_a, axis=0)  # [S*A, S]
    pair_a = jnp.tile(acts, (n_s, 1))  # [S*A, A]
    logits_tab = policy.logits(policy_params, norm.obs(cells))  # [S, A]
    _, next_tab = dynamics.predict_next(dyn_params, dynamics.initial_carry((n_s * n_a,)), pair_s, pair_a, norm)
    next_tab = next_tab.reshape(n_s, n_a, n_s)
    g_tab = disc.g(disc_params, norm.obs(pair_s), norm.act(pair_a)).reshape(n_s, n_a)
    h_tab = disc.h(disc_params, norm.obs(cells))  # [S]

    def f(s, a, s2, term):
        return jnp.einsum("ns,na,sa->n", s, a, g_tab) + disc.gamma * (1.0 - term) * (s2 @ h_tab) - s @ h_tab

    return ReplayFns(
        act=lambda s, eps: gumbel_straight_through(s @ logits_tab, eps, policy.cfg.gumbel_tau),
        next=lambda c, s, a: (c, jnp.einsum("ns,na,sat->nt", s, a, next_tab)),
        f=f,
    )


def bootstrap_flags(rollout: Rollout, cut: jax.Array) -> jax.Array:
    """[T, N]: the critic is added after step t (the state gradient is cut before t + 1, or the rollout ends at t)
    unless the episode terminates at t."""
    next_cut = jnp.concatenate([cut[1:], jnp.ones_like(cut[:1])], 0)
    return next_cut & (rollout.term == 0)


def model_objective(fns: ReplayFns, rollout: Rollout, norm: Normalizer, dyn_carry0: jax.Array, spec: PathwiseSpec):
    """Pathwise objective J = (1/N) sum_n sum_t gamma^k (r_hat_t + b_t gamma V(s_hat_{t+1})) (k = steps since the
    episode started in the segment, or with spec.discount_restart `block` since the last cut of the state gradient;
    b_t = bootstrap_flags, and the V term only when fns.value is set). r_hat_t's log pi is the objective log pi of
    fns.act when it gives one (unbiased entropy gradient); the logged r_hat uses the sample log pi.

    fns: the maps with parameters bound (build them inside the loss to differentiate w.r.t. the policy).
    rollout: [T, N]; dyn_carry0: F's initial carry [N, c]. Returns (J [], metrics).
    """
    _, n = rollout.term.shape
    restart, cut = segment_flags(rollout, spec.truncation)
    boot = bootstrap_flags(rollout, cut)
    discount_from = cut if spec.discount_restart == "block" else restart

    def body(carry, x):
        s_hat, dyn_carry, weight = carry
        tr, restart_t, cut_t, boot_t, from_t = x
        s_hat = jnp.where(cut_t[:, None], tr.obs, s_hat)
        weight = jnp.where(from_t, 1.0, weight)
        dyn_carry = jnp.where(restart_t[:, None], 0.0, dyn_carry)
        act, logp, *objective_logp = fns.act(s_hat, tr.eps)
        dyn_carry, pred = fns.next(dyn_carry, s_hat, act)
        err = jnp.sqrt(jnp.mean(((tr.next_obs - pred) / norm.delta_std) ** 2, -1))
        if spec.imagined:  # clipped to the expert range in value only: a plain clip would zero the gradient there
            s_next = pred + sg(jnp.clip(pred, norm.obs_lo, norm.obs_hi) - pred)
        else:
            s_next = pred + sg(tr.next_obs - pred)
        f = fns.f(s_hat, act, s_next, tr.term)
        r_obj = generator_reward(f, objective_logp[0] if objective_logp else logp, spec.entropy_weight)
        tail = 0.0 if fns.value is None else jnp.where(boot_t, spec.gamma * fns.value(s_next), 0.0)
        return (s_next, dyn_carry, weight * spec.gamma), (weight * (r_obj + tail),
                                                          generator_reward(f, logp, spec.entropy_weight), err)

    init = (jnp.zeros_like(rollout.obs[0]), dyn_carry0, jnp.ones((n,)))
    _, (weighted, r_hat, err) = jax.lax.scan(body, init, (rollout, restart, cut, boot, discount_from))
    objective = jnp.sum(weighted) / n
    return objective, {"r_hat": jnp.mean(r_hat), "model_err": jnp.mean(err)}


def sim_objective(policy_params, disc_params, env: Env, env_state: EnvState, key: jax.Array, horizon: int,
                  norm: Normalizer, policy: Policy, disc: AirlDiscriminator, spec: PathwiseSpec):
    """`sim` mode: J through env.step itself (MJX with one solver iteration). env_state [N].

    Returns (J [], (new env_state [N], Rollout [T, N], metrics)). The scan body is rematerialised
    (jax.checkpoint) to bound memory; the state gradient is cut every `truncation` steps (and with
    spec.discount_restart `block` the discount restarts there). J's -alpha log pi is Policy.act_terms' objective
    log pi; the Rollout and the logged r_hat keep the sample's.
    """
    n = env_state.obs.shape[0]

    @jax.checkpoint
    def body(carry, x):
        state, weight = carry
        key_t, t = x
        if spec.truncation > 0:
            state = jax.lax.cond(t % spec.truncation == 0, sg, lambda s: s, state)
            if spec.discount_restart == "block":
                weight = jnp.where(t % spec.truncation == 0, 1.0, weight)
        eps = policy.noise(key_t, (n,))
        act, logp, objective_logp = policy.act_terms(policy_params, norm.obs(state.obs), eps)
        new_state, out = jax.vmap(env.step)(state, act)
        f = disc.f(disc_params, norm.obs(state.obs), norm.act(act), norm.obs(out.next_obs), out.term)
        r_hat = generator_reward(f, logp, spec.entropy_weight)
        r_obj = generator_reward(f, objective_logp, spec.entropy_weight)
        done = jnp.maximum(out.term, out.trunc)
        tr = Rollout(obs=state.obs, act=act, eps=eps, logp=logp, next_obs=out.next_obs, reward=out.reward,
                     term=out.term, trunc=out.trunc)
        return (new_state, jnp.where(done > 0, 1.0, weight * spec.gamma)), (weight * r_obj, sg(r_hat), sg(tr))

    (new_state, _), (weighted, r_hat, rollout) = jax.lax.scan(
        body, (env_state, jnp.ones((n,))), (jax.random.split(key, horizon), jnp.arange(horizon)))
    return jnp.sum(weighted) / n, (sg(new_state), rollout, {"r_hat": jnp.mean(r_hat)})
