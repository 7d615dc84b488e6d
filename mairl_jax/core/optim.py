"""Optimiser helpers: the non-finite guard shared by every update."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def all_finite(tree) -> jax.Array:
    """[] bool: every leaf of tree is finite."""
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else jnp.bool_(True)


def guarded_step(tx: optax.GradientTransformation, params, opt_state, grads, enabled=True):
    """Applies grads unless any is non-finite or `enabled` ([] bool) is False (then params and opt_state are kept).

    Returns (params, opt_state, finite [] bool). Unlike optax.apply_if_finite this never applies a
    non-finite update after a streak; the host loop halts the run instead.
    """
    finite = all_finite(grads)
    apply = jnp.logical_and(finite, enabled)
    safe = jax.tree.map(lambda g: jnp.where(finite, g, 0.0), grads)
    updates, new_opt = tx.update(safe, opt_state, params)
    new_params = optax.apply_updates(params, updates)
    keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(apply, a, b), new, old)
    return keep(new_params, params), keep(new_opt, opt_state), finite
