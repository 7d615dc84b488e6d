"""Evaluation metrics (pure numpy): Pearson correlation, EPIC distance, reward shaping helpers, normalised return.

Shapes use S = number of states, A = number of actions. Rewards in the "sas" form are tensors R[s, a, s'].
"""
from __future__ import annotations

import numpy as np


def pearson(x, y) -> float:
    """Pearson correlation of x and y, both flattened (same number of elements).

    Returns 0.0 (never NaN) when either input is constant (zero variance up to round-off).
    """
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"pearson: sizes differ ({x.size} vs {y.size})")
    if x.size < 2:
        return 0.0
    xc, yc = x - x.mean(), y - y.mean()
    nx, ny = np.sqrt(xc @ xc), np.sqrt(yc @ yc)
    eps = 1e-12
    if nx <= eps * (1.0 + np.abs(x).max()) * np.sqrt(x.size) or ny <= eps * (1.0 + np.abs(y).max()) * np.sqrt(y.size):
        return 0.0
    return float(np.clip((xc @ yc) / (nx * ny), -1.0, 1.0))


def canonicalize(r_sas, gamma: float) -> np.ndarray:
    """EPIC canonicalisation of R [S, A, S] -> [S, A, S].

    C(R)(s, a, s') = R(s, a, s') + E[gamma R(s', A, S') - R(s, A, S') - gamma R(S, A, S')], with S and S'
    uniform over states and A uniform over actions, all independent. Invariant to potential shaping
    R + gamma phi(s') - phi(s) and to adding constants.
    """
    r = np.asarray(r_sas, np.float64)
    if r.ndim != 3 or r.shape[0] != r.shape[2]:
        raise ValueError(f"canonicalize: expected [S, A, S], got {list(r.shape)}")
    m = r.mean(axis=(1, 2))  # m[x] = E_{A, S'} R(x, A, S')  [S]
    return r + gamma * m[None, None, :] - m[:, None, None] - gamma * r.mean()


def epic_distance(r1_sas, r2_sas, gamma: float) -> float:
    """EPIC pseudo-distance between R1 and R2 (both [S, A, S]), in [0, 1].

    D = sqrt((1 - rho) / 2), rho the Pearson correlation of the canonicalised rewards taken over the
    coverage distribution uniform over all (s, a, s') triples (every entry of the tensor equally weighted,
    including transitions the dynamics cannot produce). 0 iff equal up to shaping and positive scale;
    1 for R vs -R. A constant canonical reward has rho = 0 by convention (see `pearson`). Tiny negative
    round-off under the square root is clipped to 0.
    """
    rho = pearson(canonicalize(r1_sas, gamma), canonicalize(r2_sas, gamma))
    return float(np.sqrt(max((1.0 - rho) / 2.0, 0.0)))


def state_reward_to_sas(r_s, num_actions: int) -> np.ndarray:
    """State-only reward r [S] -> R [S, A, S] with R(s, a, s') = r(s)."""
    r = np.asarray(r_s, np.float64).ravel()
    return np.broadcast_to(r[:, None, None], (r.size, num_actions, r.size)).copy()


def shaped(r_sas, potential, gamma: float) -> np.ndarray:
    """Potential-shaped reward [S, A, S]: R(s, a, s') + gamma * phi(s') - phi(s), potential phi [S]."""
    r = np.asarray(r_sas, np.float64)
    phi = np.asarray(potential, np.float64).ravel()
    return r + gamma * phi[None, None, :] - phi[:, None, None]


def normalized_return(ret: float, random_ret: float, expert_ret: float) -> float:
    """(ret - random_ret) / (expert_ret - random_ret): 0 = random policy, 1 = expert. NaN if expert == random."""
    den = float(expert_ret) - float(random_ret)
    if den == 0.0:
        return float("nan")
    return (float(ret) - float(random_ret)) / den
