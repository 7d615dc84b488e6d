"""The paper's diagnostic GridWorld: 5x5 = 25 states, 5 actions, random initial state, a reward map.

Observations are one-hot vectors of the 25 cells (index = row * 5 + col); actions are one-hot of
(Stop, Left, Right, Up, Down); moving into a wall stays put. The reward of a step is the map's value of the
cell the agent is in (r(s), state-only), so a state-only learned reward g(s) can recover the map exactly up
to shaping and scale. Episodes are truncated after `episode_length` steps (never terminated).
Also holds the tabular tools (transition tensor, soft value iteration, exact evaluation) that the expert and
the tabular baselines use.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Episodes, EnvSpec, EnvState, StepOut

SIZE = 5
NUM_STATES = SIZE * SIZE
ACTIONS = ("stop", "left", "right", "up", "down")
NUM_ACTIONS = len(ACTIONS)
_MOVES = np.array([[0, 0], [0, -1], [0, 1], [-1, 0], [1, 0]])  # (d_row, d_col) per action


def default_reward_map() -> np.ndarray:
    """The shipped map [5, 5]: two separated high-reward areas (top-right peak 1.0, bottom-left peak 0.8)."""
    return np.array(
        [
            [0.0, 0.0, 0.1, 0.5, 1.0],
            [0.0, 0.0, 0.0, 0.1, 0.5],
            [0.0, 0.0, 0.0, 0.0, 0.1],
            [0.4, 0.1, 0.0, 0.0, 0.0],
            [0.8, 0.4, 0.0, 0.0, 0.0],
        ],
        dtype=np.float32,
    )


def load_reward_map(path: str | Path) -> np.ndarray:
    """Reads a [5, 5] finite float map from a .npy file; raises a one-line ValueError otherwise."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: cannot read a reward map ({err})".replace("\n", " ")) from None
    if arr.shape != (SIZE, SIZE) or arr.dtype.kind not in "fiu":
        raise ValueError(f"{path}: reward map must be a {SIZE}x{SIZE} number array, found {arr.dtype}{list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: reward map has NaN or Inf")
    return arr.astype(np.float32)


def transition_table(blocked: tuple[int, ...] = ()) -> np.ndarray:
    """next_state[s, a] -> s' (int [25, 5]) of the deterministic grid; moving into a `blocked` cell (an inner
    wall, cell indices) stays put like moving into the outer wall."""
    rows, cols = np.divmod(np.arange(NUM_STATES), SIZE)
    nr = np.clip(rows[:, None] + _MOVES[None, :, 0], 0, SIZE - 1)
    nc = np.clip(cols[:, None] + _MOVES[None, :, 1], 0, SIZE - 1)
    nxt = nr * SIZE + nc
    nxt = np.where(np.isin(nxt, np.asarray(blocked, np.int64)), np.arange(NUM_STATES)[:, None], nxt)
    return nxt.astype(np.int32)


def transition_matrix() -> np.ndarray:
    """P[s, a, s'] (float [25, 5, 25]) one-hot transition tensor."""
    return np.eye(NUM_STATES, dtype=np.float32)[transition_table()]


def soft_value_iteration(reward_s: np.ndarray, gamma: float = 0.9, temperature: float = 1.0, iters: int = 500,
                         blocked: tuple[int, ...] = ()):
    """Soft (MaxEnt) value iteration with state reward r(s) on the grid.

    reward_s: [25]. Returns (pi [25, 5] action probabilities, V [25], Q [25, 5]) with
    Q = r(s) + gamma * V(s'), V = T * logsumexp(Q / T), pi = exp((Q - V) / T). blocked: see transition_table.
    """
    nxt = transition_table(blocked)
    r = np.asarray(reward_s, np.float64)
    v = np.zeros(NUM_STATES)
    for _ in range(iters):
        q = r[:, None] + gamma * v[nxt]
        v = temperature * _logsumexp(q / temperature)
    q = r[:, None] + gamma * v[nxt]
    pi = np.exp((q - v[:, None]) / temperature)
    return pi / pi.sum(1, keepdims=True), v, q


def _logsumexp(x: np.ndarray) -> np.ndarray:
    m = x.max(1)
    return m + np.log(np.exp(x - m[:, None]).sum(1))


def exact_return(pi: np.ndarray, reward_s: np.ndarray, episode_length: int) -> float:
    """Expected undiscounted episode return of tabular policy pi [25, 5] from a uniform initial state."""
    nxt = transition_table()
    d = np.full(NUM_STATES, 1.0 / NUM_STATES)
    total = 0.0
    for _ in range(episode_length):
        total += float(d @ reward_s)
        d_next = np.zeros(NUM_STATES)
        np.add.at(d_next, nxt.ravel(), (d[:, None] * pi).ravel())
        d = d_next
    return total


@dataclasses.dataclass(frozen=True)
class GridWorld:
    """Functional GridWorld env (see module docstring). reward_map: [5, 5]."""

    reward_map: np.ndarray = dataclasses.field(default_factory=default_reward_map)
    episode_length: int = 20
    blocked: tuple[int, ...] = ()  # inner wall cells (changed dynamics for reward transfer); never a start cell
    gamma: float = 0.9  # the discount its soft-optimal expert is optimal for (generate_demos, expert_act_fn)

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec("gridworld", NUM_STATES, NUM_ACTIONS, discrete=True, episode_length=self.episode_length)

    # The built-in expert (capabilities the harness looks for, as in envs/pointmass.py).
    def generate_demos(self, seed: int, episodes: int) -> Episodes:
        """`episodes` episodes of episode_length steps of the soft-VI expert, deterministic given seed."""
        pi = expert_policy(self, self.gamma)
        return Episodes.concat("gridworld", sample_episodes(pi, self, seed, episodes, self.episode_length))

    def expert_act_fn(self):
        """The soft-VI expert's act_fn(obs [E, 25], key) -> one-hot action [E, 5] for evaluate.episode_returns."""
        return tabular_act_fn(expert_policy(self, self.gamma))

    def reset(self, key: jax.Array) -> EnvState:
        """Uniform random initial cell. Returns EnvState with obs [25] one-hot, inner = cell index."""
        key, key_cell = jax.random.split(key)
        if self.blocked:
            free = np.setdiff1d(np.arange(NUM_STATES), self.blocked)
            cell = jnp.asarray(free)[jax.random.randint(key_cell, (), 0, free.size)]
        else:
            cell = jax.random.randint(key_cell, (), 0, NUM_STATES)
        return EnvState(obs=_one_hot(cell), t=jnp.int32(0), key=key, inner=cell)

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """action: [5] one-hot (argmax is taken). Auto-resets after the time limit."""
        cell = state.inner
        nxt = jnp.asarray(transition_table(self.blocked))[cell, jnp.argmax(action)]
        reward = jnp.asarray(self.reward_map.reshape(-1))[cell]
        t = state.t + 1
        trunc = (t >= self.episode_length).astype(jnp.float32)
        fresh = self.reset(state.key)
        done = trunc > 0
        new_cell = jnp.where(done, fresh.inner, nxt)
        new_state = EnvState(
            obs=_one_hot(new_cell), t=jnp.where(done, 0, t).astype(jnp.int32), key=fresh.key, inner=new_cell
        )
        out = StepOut(next_obs=_one_hot(nxt), reward=reward, term=jnp.float32(0.0), trunc=trunc)
        return new_state, out


def _one_hot(cell: jax.Array) -> jax.Array:
    return jax.nn.one_hot(cell, NUM_STATES, dtype=jnp.float32)


def make_gridworld(reward_map: str | Path | np.ndarray | None = None, episode_length: int = 20,
                   blocked: tuple[int, ...] = (), gamma: float = 0.9) -> GridWorld:
    """Factory: reward_map is None (shipped map), a [5, 5] array, or a .npy path; blocked: inner wall cells;
    gamma: the expert's discount."""
    if reward_map is None:
        rmap = default_reward_map()
    elif isinstance(reward_map, (str, Path)):
        rmap = load_reward_map(reward_map)
    else:
        rmap = np.asarray(reward_map, np.float32)
    return GridWorld(reward_map=rmap, episode_length=episode_length, blocked=tuple(int(c) for c in blocked),
                     gamma=float(gamma))


def expert_policy(env: GridWorld, gamma: float = 0.9, temperature: float = 1.0) -> np.ndarray:
    """The soft-value-iteration expert of `env`'s true reward: pi [25, 5]."""
    pi, _, _ = soft_value_iteration(env.reward_map.reshape(-1), gamma, temperature, blocked=env.blocked)
    return pi


def tabular_act_fn(pi: np.ndarray):
    """act_fn(obs [E, 25] one-hot, key) -> one-hot action [E, 5] sampled from tabular policy pi [25, 5]."""
    logits = jnp.log(jnp.asarray(pi) + 1e-30)
    return lambda obs, k: jax.nn.one_hot(jax.random.categorical(k, obs @ logits), pi.shape[1])


def sample_episodes(pi: np.ndarray, env: GridWorld, seed: int, episodes: int, steps: int):
    """Rolls tabular policy pi [25, 5] from uniform initial cells; deterministic given seed.

    Returns a list of (obs [steps+1, 25], act [steps, 5], rew [steps], terminated=False) one-hot episodes.
    """
    rng = np.random.default_rng(seed)
    nxt, rmap, eye_s, eye_a = transition_table(env.blocked), env.reward_map.reshape(-1), np.eye(NUM_STATES), np.eye(NUM_ACTIONS)
    cum = np.cumsum(pi, axis=1)
    out = []
    for _ in range(episodes):
        cells = [int(rng.integers(NUM_STATES))]
        acts = []
        for _ in range(steps):
            a = int(min(np.searchsorted(cum[cells[-1]], rng.random(), side="right"), NUM_ACTIONS - 1))
            acts.append(a)
            cells.append(int(nxt[cells[-1], a]))
        rew = rmap[cells[:-1]]
        out.append((eye_s[cells].astype(np.float32), eye_a[acts].astype(np.float32), rew.astype(np.float32), False))
    return out
