"""Tabular IRL baselines for the GridWorld: MaxEnt IRL (soft value iteration) and LP-IRL (Ng & Russell 2000).

Both recover a state-only reward r [S] from demonstrations and a deterministic transition table
next_state [S, A] (defaults to the GridWorld's `transition_table()`). Demonstrations are either the list of
one-hot episodes returned by `envs.gridworld.sample_episodes`, or a tuple of integer arrays
(states, actions) of shape [N, L] (N episodes of L steps; -1 pads shorter episodes) or [M] (one episode).
Everything is plain numpy (plus scipy.optimize.linprog for LP-IRL) and deterministic.
"""
from __future__ import annotations

import numpy as np


def episodes_to_indices(episodes) -> tuple[np.ndarray, np.ndarray]:
    """One-hot episodes [(obs [L+1, S], act [L, A], rew [L], terminated), ...] -> (states, actions).

    states [N, L] int: the cell in which each action was taken (obs[:-1]); actions [N, L] int.
    Episodes of different lengths are padded with -1 up to the longest one.
    A tuple (states, actions) of integer arrays is passed through (1-D [M] becomes one episode [1, M]).
    """
    if isinstance(episodes, tuple) and len(episodes) == 2 and not isinstance(episodes[0], (tuple, list)):
        s = np.atleast_2d(np.asarray(episodes[0], np.int64))
        a = np.atleast_2d(np.asarray(episodes[1], np.int64))
        if s.shape != a.shape:
            raise ValueError(f"states {list(s.shape)} and actions {list(a.shape)} differ in shape")
        return s, a
    eps = list(episodes)
    if not eps:
        raise ValueError("no demonstrations given")
    length = max(len(ep[1]) for ep in eps)
    states = np.full((len(eps), length), -1, np.int64)
    actions = np.full((len(eps), length), -1, np.int64)
    for i, ep in enumerate(eps):
        obs, act = np.asarray(ep[0]), np.asarray(ep[1])
        n = len(act)
        states[i, :n] = obs[:n].argmax(-1)
        actions[i, :n] = act.argmax(-1)
    return states, actions


def _default_next_state(next_state):
    if next_state is not None:
        return np.asarray(next_state, np.int64)
    from envs.gridworld import transition_table  # lazy: keeps this module importable without jax

    return transition_table().astype(np.int64)


def _soft_vi(r, nxt, gamma, temperature, v0=None, tol=1e-10, max_iters=2000):
    """Infinite-horizon discounted soft VI, warm-started from v0. Returns (pi [S, A], v [S])."""
    v = np.zeros(nxt.shape[0]) if v0 is None else v0.copy()
    for _ in range(max_iters):
        q = r[:, None] + gamma * v[nxt]
        m = q.max(1)
        v_new = m + temperature * np.log(np.exp((q - m[:, None]) / temperature).sum(1))
        done = np.max(np.abs(v_new - v)) < tol
        v = v_new
        if done:
            break
    q = r[:, None] + gamma * v[nxt]
    pi = np.exp((q - v[:, None]) / temperature)
    return pi / pi.sum(1, keepdims=True), v


def _discounted_visitation(pi, nxt, d0, alive, gamma):
    """sum_t gamma^t alive[t] d_t [S] with d_0 = d0 and d_{t+1}(s') = sum_{s,a} d_t(s) pi(a|s) [nxt[s,a] = s']."""
    num_states = nxt.shape[0]
    d, mu = d0.copy(), np.zeros(num_states)
    flat = nxt.ravel()
    for t in range(len(alive)):
        mu += (gamma**t) * alive[t] * d
        d = np.bincount(flat, weights=(d[:, None] * pi).ravel(), minlength=num_states)
    return mu


def maxent_irl(
    episodes,
    gamma: float = 0.9,
    temperature: float = 1.0,
    iters: int = 200,
    lr: float = 0.1,
    l2: float = 0.0,
    next_state=None,
) -> np.ndarray:
    """MaxEnt IRL with a state-only reward table: returns r [S] (mean zero; the policy ignores constants).

    Model: the stationary soft-optimal policy of infinite-horizon discounted soft value iteration
    (Q = r(s) + gamma V(s'), V = T logsumexp(Q / T)), i.e. the same model that generates the GridWorld
    expert, so the true reward is an exact fixed point. Visitation: discounted state visitation truncated
    at the demonstration length L, mu(s) = sum_{t<L} gamma^t P(s_t = s), for the demos (empirical) and for
    the learner's policy rolled from the demos' empirical initial-state distribution for the same L steps.
    Both sides see the same horizon and weighting, so E[gradient] = 0 whenever the learner's policy equals
    the expert's; as L -> infinity it is the exact gradient of the concave infinite-horizon maximum causal
    entropy dual E_demo[sum_t gamma^t r(s_t)] - E_{s0}[V(s0)] (Bloem & Bambos 2014). Gradient ascent on
    mu_expert - mu_learner - l2 * r with Adam (step lr), `iters` steps, r initialised to zero.

    episodes: one-hot episodes or (states, actions) int arrays, see `episodes_to_indices`.
    next_state: int [S, A] deterministic transition table (default: GridWorld).
    """
    nxt = _default_next_state(next_state)
    num_states = nxt.shape[0]
    states, _ = episodes_to_indices(episodes)
    mask = states >= 0
    n_eps, length = states.shape
    disc = gamma ** np.arange(length)
    mu_e = np.bincount(states[mask], weights=np.broadcast_to(disc, states.shape)[mask], minlength=num_states) / n_eps
    first = states[:, 0]
    d0 = np.bincount(first[first >= 0], minlength=num_states).astype(np.float64)
    d0 /= max(d0.sum(), 1.0)
    alive = mask.mean(0)  # fraction of episodes still running at step t (lengths assumed independent of s0)

    r = np.zeros(num_states)
    m1, m2 = np.zeros(num_states), np.zeros(num_states)
    b1, b2, eps = 0.9, 0.999, 1e-8
    v = None
    for k in range(1, iters + 1):
        pi, v = _soft_vi(r, nxt, gamma, temperature, v0=v)
        grad = mu_e - _discounted_visitation(pi, nxt, d0, alive, gamma) - l2 * r
        m1 = b1 * m1 + (1 - b1) * grad
        m2 = b2 * m2 + (1 - b2) * grad**2
        r = r + lr * (m1 / (1 - b1**k)) / (np.sqrt(m2 / (1 - b2**k)) + eps)
    return r - r.mean()


def lp_irl(
    episodes,
    gamma: float = 0.9,
    l1: float = 0.1,
    r_max: float = 1.0,
    next_state=None,
) -> np.ndarray:
    """Ng & Russell (2000) linear-programming IRL (finite state space, known dynamics): returns r [S].

    The expert policy pi_E(s) is the most frequent demonstrated action in s (ties: lowest action index;
    unvisited states: action 0, Stop). With P_pi the transition matrix of pi_E and
    W = (I - gamma P_pi)^-1 (so V = W r), solve
        max_r  sum_s min_{a in B(s)} (P_pi(s) - P_a(s)) W r  -  l1 * ||r||_1
        s.t.   (P_pi(s) - P_a(s)) W r >= 0  for all s, a in B(s);   |r(s)| <= r_max,
    where B(s) are the actions whose successor differs from pi_E(s)'s (an action with the same successor,
    e.g. bumping a wall vs Stop, is indistinguishable and would force a zero margin). Solved with
    scipy.optimize.linprog (HiGHS) over variables [r, t (per-state margins), u (|r| bounds)].
    """
    from scipy.optimize import linprog

    nxt = _default_next_state(next_state)
    num_states, num_actions = nxt.shape
    states, actions = episodes_to_indices(episodes)
    mask = states >= 0
    counts = np.zeros((num_states, num_actions))
    np.add.at(counts, (states[mask], actions[mask]), 1.0)
    pi_e = counts.argmax(1)  # all-zero rows (unvisited) -> 0 = Stop

    eye = np.eye(num_states)
    p_pi = eye[nxt[np.arange(num_states), pi_e]]
    w = np.linalg.inv(eye - gamma * p_pi)  # [S, S]
    # variables x = [r (S), t (S), u (S)]
    rows_margin, rows_pos = [], []
    for s in range(num_states):
        for a in range(num_actions):
            if nxt[s, a] == nxt[s, pi_e[s]]:
                continue
            diff = (p_pi[s] - eye[nxt[s, a]]) @ w  # [S]: margin of pi_E(s) over a, linear in r
            row_t = np.zeros(3 * num_states)
            row_t[:num_states] = -diff
            row_t[num_states + s] = 1.0  # t_s - diff @ r <= 0
            rows_margin.append(row_t)
            row_p = np.zeros(3 * num_states)
            row_p[:num_states] = -diff  # -diff @ r <= 0
            rows_pos.append(row_p)
    z = np.zeros((num_states, num_states))
    abs_rows = np.block([[eye, z, -eye], [-eye, z, -eye]])  # r - u <= 0, -r - u <= 0
    a_ub = np.vstack(rows_margin + rows_pos + [abs_rows]) if rows_margin else abs_rows
    b_ub = np.zeros(a_ub.shape[0])
    has_alt = np.zeros(num_states, bool)
    for s in range(num_states):
        has_alt[s] = np.any(nxt[s] != nxt[s, pi_e[s]])
    c = np.concatenate([np.zeros(num_states), -has_alt.astype(float), l1 * np.ones(num_states)])  # minimise
    bounds = (
        [(-r_max, r_max)] * num_states
        + [(None, None) if h else (0.0, 0.0) for h in has_alt]
        + [(0.0, r_max)] * num_states
    )
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"lp_irl: linprog failed ({res.message})")
    return np.asarray(res.x[:num_states], np.float64)
