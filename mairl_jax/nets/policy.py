"""Policies with reparameterised sampling: a = act(params, obs, eps) for noise eps drawn by `noise`.

Replaying stored noise through `act` reproduces a collected action exactly while giving its pathwise
derivative. Continuous envs: a Gaussian whose samples are clipped to the action box (default; log pi is the
censored-Gaussian probability, so expert actions at +-1 are likely, not impossible), tanh-squashed, or plain; Gumbel-softmax straight-through for
discrete ones (the env receives the one-hot argmax; gradients flow through the soft sample). A continuous env's
binary dimensions (EnvSpec.binary_actions, with policy.binary_actions `env`) are Bernoulli: a in {-1, +1}, on with
probability sigmoid(logit), the logit in the Gaussian mean's slot, sampled straight-through from logistic noise.
"""
from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mairl_jax.config import PolicyConfig
from mairl_jax.nets.networks import MLP

_LOG_2PI = jnp.log(2.0 * jnp.pi)


class _PolicyNet(nn.Module):
    cfg: PolicyConfig
    out: int

    @nn.compact
    def __call__(self, obs_n: jax.Array) -> jax.Array:
        return MLP(self.cfg.hidden, self.cfg.depth, self.out, out_scale=0.01)(obs_n)


@dataclasses.dataclass(frozen=True)
class Policy:
    """Stateless policy description; parameters are passed explicitly. Inputs are normalised obs [..., do]."""

    cfg: PolicyConfig
    act_dim: int
    discrete: bool
    binary: tuple = ()  # continuous only: the Bernoulli action indices

    @classmethod
    def for_env(cls, cfg: PolicyConfig, env) -> "Policy":
        """The policy of `env` (its EnvSpec's act_dim, discrete and, with cfg.binary_actions `env`, binary_actions)."""
        binary = tuple(env.spec.binary_actions) if cfg.binary_actions == "env" else ()
        return cls(cfg, env.spec.act_dim, env.spec.discrete, binary)

    @property
    def _is_binary(self) -> np.ndarray:
        """[act_dim] bool, static: True at the Bernoulli dimensions."""
        return np.isin(np.arange(self.act_dim), self.binary)

    @property
    def net(self) -> _PolicyNet:
        return _PolicyNet(self.cfg, self.act_dim if self.discrete else 2 * self.act_dim)

    def init(self, key: jax.Array, obs_dim: int, norm=None, expert_act: jax.Array | None = None):
        """Parameters for obs of length obs_dim. Continuous with the expert normaliser `norm`: the initial policy
        is the expert's action marginal (mean act_mean clipped into the box, std act_std * exp(init_log_std)),
        so that expert actions and the policy's own samples start equally likely (the AIRL logit uses log pi).
        With cfg.mean_frame 'expert' the params also hold that frame, {'mean_frame': {'center', 'scale'} [da]},
        constant in training (see _gaussian); with cfg.action_bound 'auto' the dimensions that are clipped,
        {'action_box': {'clip'}} [da] (expert_at_bound of the expert's actions expert_act [M, da]), also constant."""
        params = self.net.init(key, jnp.zeros((obs_dim,)))
        if self.discrete:
            return params
        if norm is not None:
            params = self._expert_marginal(params, norm)
        if self.cfg.action_bound == "auto":
            params = {**params, "action_box": {"clip": expert_at_bound(expert_act, self.act_dim)}}
        return params

    def _expert_marginal(self, params, norm):
        """params whose head starts at the expert's action marginal (and, framed, hold the frame). A Bernoulli
        dimension's logit starts at logit(P(expert on)), P from its mean action in {-1, +1}, and moves in logit units."""
        p_on = jnp.clip((norm.act_mean + 1.0) / 2.0, 0.02, 0.98)
        center = jnp.where(self._is_binary, jnp.log(p_on / (1.0 - p_on)), jnp.clip(norm.act_mean, -0.9, 0.9))
        scale = jnp.where(self._is_binary, 1.0, norm.act_std)
        framed = self.cfg.mean_frame == "expert"
        mlp = dict(params["params"]["MLP_0"])
        last = max((k for k in mlp if k.startswith("Dense_")), key=lambda k: int(k[len("Dense_"):]))
        # raw log-std output 0 means log_std = init_log_std (see _gaussian): the head's bias sets mu and log sigma
        mu_bias = jnp.zeros_like(center) if framed else center
        mlp[last] = {**mlp[last], "bias": jnp.concatenate([mu_bias, jnp.log(norm.act_std)])}
        params = {**params, "params": {**params["params"], "MLP_0": mlp}}
        return {**params, "mean_frame": {"center": center, "scale": scale}} if framed else params

    def noise(self, key: jax.Array, batch_shape: tuple) -> jax.Array:
        """eps [*batch_shape, act_dim]: standard normal (continuous) or standard Gumbel (discrete)."""
        shape = (*batch_shape, self.act_dim)
        return jax.random.gumbel(key, shape) if self.discrete else jax.random.normal(key, shape)

    def act(self, params, obs_n: jax.Array, eps: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Reparameterised action and its log-prob: obs_n [..., do], eps [..., da] -> ([..., da], [...])."""
        return self.act_terms(params, obs_n, eps)[:2]

    def act_terms(self, params, obs_n: jax.Array, eps: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(action [..., da], log pi [...], objective log pi [...]) for obs_n [..., do], eps [..., da].

        log pi is the sample's log-prob (D's logit, the rollout, the logged metrics). The objective log pi is what
        the pathwise policy objective puts in -alpha log pi: its expectation over eps equals E[log pi] and its
        gradient is unbiased. It is the sample log pi on tanh / none / Bernoulli / discrete dimensions (smooth in
        the parameters, or straight-through); on clipped dimensions with cfg.entropy_estimator `closed_form` it
        is -H(mu, sigma), the censored Gaussian's closed-form entropy (censored_entropy) at the same state: the
        sample log pi jumps at the bound (density inside, tail mass at +-1), so its pathwise derivative misses
        the boundary term. `pathwise`: the sample log pi there too (biased; reproduces older runs)."""
        if self.discrete:
            a, logp = gumbel_straight_through(self.logits(params, obs_n), eps, self.cfg.gumbel_tau)
            return a, logp, logp
        mu, log_std = self._gaussian(params, obs_n)
        u = mu + jnp.exp(log_std) * eps
        clipped = jnp.clip(u, -1.0, 1.0)
        smooth = lambda a, logp: (a, logp, logp)
        clip_logp = _censored_logp(clipped, mu, log_std)
        clip_obj = -censored_entropy(mu, log_std) if self.cfg.entropy_estimator == "closed_form" else clip_logp
        per_kind = {"tanh": smooth(jnp.tanh(u), _normal_logpdf(eps, log_std) - _log_tanh_jacobian(u)),
                    "clip": (clipped, clip_logp, clip_obj),
                    "none": smooth(u, _normal_logpdf(eps, log_std))}
        a, logp, logp_obj = self._per_dimension(params, per_kind)
        if self.binary:
            on, logp_on = binary_straight_through(mu, logistic_from_normal(eps), self.cfg.gumbel_tau)
            a = jnp.where(self._is_binary, 2.0 * on - 1.0, a)
            logp, logp_obj = (jnp.where(self._is_binary, logp_on, x) for x in (logp, logp_obj))
        return a, jnp.sum(logp, axis=-1), jnp.sum(logp_obj, axis=-1)

    def log_prob(self, params, obs_n: jax.Array, action: jax.Array) -> jax.Array:
        """log pi(action | obs): obs_n [..., do], action [..., da] (one-hot if discrete) -> [...]."""
        if self.discrete:
            return jnp.sum(action * jax.nn.log_softmax(self.logits(params, obs_n)), axis=-1)
        mu, log_std = self._gaussian(params, obs_n)
        density = lambda u: _normal_logpdf((u - mu) * jnp.exp(-log_std), log_std)
        u = jnp.arctanh(jnp.clip(action, -1 + 1e-6, 1 - 1e-6))
        per_kind = {"tanh": (None, density(u) - _log_tanh_jacobian(u)),
                    "clip": (None, _censored_logp(action, mu, log_std)), "none": (None, density(action))}
        logp = self._per_dimension(params, per_kind)[1]
        if self.binary:
            logp = jnp.where(self._is_binary, jax.nn.log_sigmoid(jnp.where(action > 0, mu, -mu)), logp)
        return jnp.sum(logp, axis=-1)

    def mode(self, params, obs_n: jax.Array) -> jax.Array:
        """Deterministic action [..., da]: the mean (squashed or clipped) or the most likely one-hot action; a
        Bernoulli dimension's more likely value (+1 at P(on) >= 1/2)."""
        if self.discrete:
            return jax.nn.one_hot(jnp.argmax(self.logits(params, obs_n), -1), self.act_dim)
        mu, _ = self._gaussian(params, obs_n)
        per_kind = {"tanh": (jnp.tanh(mu), None), "clip": (jnp.clip(mu, -1.0, 1.0), None), "none": (mu, None)}
        a = self._per_dimension(params, per_kind)[0]
        return jnp.where(self._is_binary, jnp.where(mu >= 0, 1.0, -1.0), a) if self.binary else a

    def _per_dimension(self, params, per_kind: dict):
        """The (action, per-component log-prob, ...) tuple of cfg.action_bound from per_kind {kind: (a, logp, ...)};
        `auto` takes each dimension's from `clip` where params['action_box']['clip'] is set, else from `tanh`."""
        if self.cfg.action_bound != "auto":
            return per_kind[self.cfg.action_bound]
        at_bound = jax.lax.stop_gradient(params["action_box"]["clip"]) > 0.5
        pick = lambda c, t: None if c is None else jnp.where(at_bound, c, t)
        return tuple(pick(c, t) for c, t in zip(per_kind["clip"], per_kind["tanh"]))

    def logits(self, params, obs_n: jax.Array) -> jax.Array:
        """Discrete only: action logits [..., da]."""
        return self.net.apply(params, obs_n)

    def probs(self, params, obs_n: jax.Array) -> jax.Array:
        """Discrete only: action probabilities [..., da]."""
        return jax.nn.softmax(self.net.apply(params, obs_n), -1)

    def _gaussian(self, params, obs_n: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(mu, log_std) [..., da] of the Gaussian before squashing / clipping."""
        mu, raw = jnp.split(self.net.apply({"params": params["params"]}, obs_n), 2, axis=-1)
        frame = params.get("mean_frame")
        if frame is not None:  # fixed at init: the gradient must not move the frame itself
            mu = jax.lax.stop_gradient(frame["center"]) + jax.lax.stop_gradient(frame["scale"]) * mu
        log_std = jnp.clip(self.cfg.init_log_std + raw, self.cfg.min_log_std, self.cfg.max_log_std)
        return mu, log_std


def expert_at_bound(expert_act: jax.Array | None, act_dim: int) -> jax.Array:
    """[act_dim] float 1.0 where some expert action [M, act_dim] lies at the box's bound (|a| >= 1 - 1e-3), so
    the `auto` action bound clips that dimension (a tanh squash gives such actions log pi ~ -60 per component,
    which D then uses to tell the expert apart); 0.0 where every expert action is interior (tanh: smooth, its
    gradient never vanishes). No expert actions: clip everywhere."""
    if expert_act is None:
        return jnp.ones((act_dim,), jnp.float32)
    return jnp.any(jnp.abs(expert_act) >= 1.0 - 1e-3, axis=0).astype(jnp.float32)


def gumbel_straight_through(logits: jax.Array, gumbel: jax.Array, tau: float):
    """(action [..., da], log pi [...]). Forward: one-hot argmax of (logits + gumbel); backward: gradient of softmax((logits + gumbel) / tau)."""
    y_soft = jax.nn.softmax((logits + gumbel) / tau, axis=-1)
    y_hard = jax.nn.one_hot(jnp.argmax(y_soft, -1), logits.shape[-1])
    y = y_soft + jax.lax.stop_gradient(y_hard - y_soft)
    return y, jnp.sum(y * jax.nn.log_softmax(logits), axis=-1)


def binary_straight_through(logit: jax.Array, noise: jax.Array, tau: float):
    """(on [...] in {0, 1}, log pi(on) [...]) of a Bernoulli(sigmoid(logit)) sample from logistic noise [...].
    Forward: on = 1 where logit + noise > 0; backward: gradient of sigmoid((logit + noise) / tau)."""
    z = logit + noise
    soft = jax.nn.sigmoid(z / tau)
    on = soft + jax.lax.stop_gradient((z > 0).astype(soft.dtype) - soft)
    return on, on * jax.nn.log_sigmoid(logit) + (1.0 - on) * jax.nn.log_sigmoid(-logit)


def logistic_from_normal(eps: jax.Array) -> jax.Array:
    """Standard logistic noise [...] from standard normal eps [...] (log u - log(1 - u), u = Phi(eps)), so the
    policy's noise stays one normal draw per dimension and replaying eps replays a Bernoulli sample."""
    return jax.scipy.special.log_ndtr(eps) - jax.scipy.special.log_ndtr(-eps)


def _normal_logpdf(z: jax.Array, log_std: jax.Array) -> jax.Array:
    """Per-component log N(mu + sigma z; mu, sigma) [..., da]."""
    return -0.5 * z**2 - log_std - 0.5 * _LOG_2PI


def _censored_logp(a: jax.Array, mu: jax.Array, log_std: jax.Array) -> jax.Array:
    """Per-component log-prob [..., da] of a = clip(u, -1, 1), u ~ N(mu, sigma): the Gaussian density inside the
    box, the tail mass P(u >= 1) or P(u <= -1) at a bound (the action the env receives there)."""
    inv_std = jnp.exp(-log_std)
    upper = jax.scipy.special.log_ndtr((mu - 1.0) * inv_std)
    lower = jax.scipy.special.log_ndtr((-1.0 - mu) * inv_std)
    inside = _normal_logpdf((a - mu) * inv_std, log_std)
    edge = 1.0 - 1e-6
    return jnp.where(a >= edge, upper, jnp.where(a <= -edge, lower, inside))


def censored_entropy(mu: jax.Array, log_std: jax.Array) -> jax.Array:
    """Per-component entropy [..., da] of a = clip(u, -1, 1), u ~ N(mu, sigma^2), under the measure of
    _censored_logp (Lebesgue inside the box, a point mass at each bound), so H = E[-_censored_logp(a)] exactly:
        H = -P_lo log P_lo - P_hi log P_hi - int_{-1}^{1} phi_{mu,sigma} log phi_{mu,sigma} dx,
    with lo = (-1 - mu) / sigma, hi = (1 - mu) / sigma, P_lo = Phi(lo), P_hi = Phi(-hi), Z = Phi(hi) - Phi(lo)
    and, from the truncated normal's second moment int_lo^hi z^2 phi(z) dz = Z - (hi phi(hi) - lo phi(lo)),
        -int_{-1}^{1} phi_{mu,sigma} log phi_{mu,sigma} = Z (log sigma + log(2 pi) / 2) + (Z - (hi phi(hi) - lo phi(lo))) / 2.
    Stable: the masses through log_ndtr (-P log P -> 0 as P -> 0 or 1); lo, hi clipped to +-40 where every
    term's value and derivative is 0 in float64 (mu far outside the box, or sigma -> 0)."""
    inv_std = jnp.exp(-log_std)
    lo = jnp.clip((-1.0 - mu) * inv_std, -40.0, 40.0)
    hi = jnp.clip((1.0 - mu) * inv_std, -40.0, 40.0)
    log_p_lo, log_p_hi = jax.scipy.special.log_ndtr(lo), jax.scipy.special.log_ndtr(-hi)
    # the interior mass from whichever form has no cancellation: both tails small, or both bounds in one tail
    z_mass = jnp.where(hi < 0.0, jax.scipy.special.ndtr(hi) - jax.scipy.special.ndtr(lo),
                       jnp.where(lo > 0.0, jax.scipy.special.ndtr(-lo) - jax.scipy.special.ndtr(-hi),
                                 1.0 - jnp.exp(log_p_lo) - jnp.exp(log_p_hi)))
    half_log_2pi = 0.5 * math.log(2.0 * math.pi)  # a Python float: float64 inputs stay float64
    z_pdf = lambda z: z * jnp.exp(-0.5 * z**2 - half_log_2pi)
    masses = -jnp.exp(log_p_lo) * log_p_lo - jnp.exp(log_p_hi) * log_p_hi
    return masses + z_mass * (log_std + half_log_2pi) + 0.5 * (z_mass - (z_pdf(hi) - z_pdf(lo)))


def _log_tanh_jacobian(u: jax.Array) -> jax.Array:
    # log(1 - tanh(u)^2), written stably: 2 * (log 2 - u - softplus(-2u)).
    return 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
