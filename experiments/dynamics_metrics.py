"""Metrics of the dynamics study (experiments/dynamics_study.py), pure JAX / numpy: k-step open-loop error of a
model on true segments, and relative Jacobian errors against a reference step function."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

KS = (1, 5, 10, 25, 50, 100)


def open_loop_errors(step_fn, carry0, obs: jax.Array, act: jax.Array, obs_std: jax.Array) -> jax.Array:
    """Open-loop error per step: step_fn(carry, s [S, do], a [S, da]) -> (carry, s' [S, do]); obs [S, L+1, do],
    act [S, L, da] true segments. Returns err [L, S]: err[k-1] = mean_i ((s_hat_k - s_k)_i / obs_std_i)^2."""
    def body(c, xs):
        carry, s_hat = c
        a, s_true = xs
        carry, s_hat = step_fn(carry, s_hat, a)
        return (carry, s_hat), jnp.mean(((s_hat - s_true) / obs_std) ** 2, -1)

    _, err = jax.lax.scan(body, (carry0, obs[:, 0]), (jnp.swapaxes(act, 0, 1), jnp.swapaxes(obs[:, 1:], 0, 1)))
    return err


def k_step_summary(err: np.ndarray, ks=KS) -> dict:
    """err [L, S] -> {k: {mean, median, nonfinite}} for k <= L (non-finite segments count as +inf in the median)."""
    out = {}
    for k in ks:
        if k > err.shape[0]:
            continue
        e = np.asarray(err[k - 1], np.float64)
        finite = np.isfinite(e)
        e = np.where(finite, e, np.inf)
        out[str(k)] = {"mean": finite_or_none(e.mean()), "median": finite_or_none(np.median(e)), "nonfinite": int((~finite).sum())}
    return out


def jacobians(f, obs: jax.Array, act: jax.Array, obs_scale: jax.Array, act_scale: jax.Array):
    """Jacobians of f(i, s [do], a [da]) -> s' [do] (i: the state's index, for a model carry) at obs [n, do], act
    [n, da], in coordinates x / scale: (d s'/d s [n, do, do], d s'/d a [n, do, da])."""
    def one(i, s, a):
        js, ja = jax.jacfwd(lambda x, y: f(i, x, y), argnums=(0, 1))(s, a)
        return js * obs_scale[None, :] / obs_scale[:, None], ja * act_scale[None, :] / obs_scale[:, None]

    return jax.lax.map(lambda x: one(*x), (jnp.arange(obs.shape[0]), obs, act))


def jacobian_errors(model_j: tuple, env_j: tuple) -> dict:
    """Relative Frobenius errors per state of model Jacobians against the env's (both as from `jacobians`):
    {'s': ||F_s - E_s|| / ||E_s||, 's_delta': the same over ||E_s - I|| (the state change), 'a': for d/da}, each [n]."""
    (fs, fa), (es, ea) = model_j, env_j
    norm = lambda x: jnp.sqrt(jnp.sum(x**2, (-2, -1)))
    d_s = norm(fs - es)
    return {"s": d_s / norm(es), "s_delta": d_s / norm(es - jnp.eye(es.shape[-1])), "a": norm(fa - ea) / norm(ea)}


def finite_or_none(x) -> float | None:
    """x as a float, or None (JSON null) if it is not finite."""
    x = float(x)
    return x if math.isfinite(x) else None
