"""Validation of demonstration arrays: raw arrays (from a file or from episodes) -> `Demonstrations`, or a
`DemoError` with a one-line message "<source>: episode <i>, field '<f>': expected <X>, found <Y>" (the episode part
only where it applies; the field part is left out for problems with the archive as a whole).

With `discrete=True` (the env takes one-hot actions, `EnvSpec.discrete`) every `act` row must be one-hot: exactly
one 1 and zeros elsewhere.
"""
from __future__ import annotations

import numpy as np

from mairl_jax.data.format import FORMAT_VERSION, Demonstrations, demo_error, episode_starts

_INT_KINDS = "iu"
_NUMERIC_KINDS = "iuf"


def _check_kind(source: str, field: str, arr: np.ndarray, kinds: str, what: str, ndim: int) -> None:
    """Raise unless arr has a dtype kind in `kinds` and `ndim` dimensions."""
    if arr.dtype.kind not in kinds:
        raise demo_error(source, field, f"{what} dtype", f"dtype {arr.dtype}")
    if arr.ndim != ndim:
        raise demo_error(source, field, f"a {ndim}-d array", f"shape {arr.shape}")


def _check_header(source: str, raw: dict) -> str:
    """Validate format_version and env; return the env name."""
    version = raw["format_version"]
    _check_kind(source, "format_version", version, _INT_KINDS, "an integer", 0)
    if int(version) != FORMAT_VERSION:
        raise demo_error(source, "format_version", str(FORMAT_VERSION), str(int(version)))
    _check_kind(source, "env", raw["env"], "U", "a unicode string", 0)
    env = str(raw["env"])
    if not env:
        raise demo_error(source, "env", "a non-empty env name", "''")
    return env


def _check_ep_len(source: str, ep_len: np.ndarray) -> np.ndarray:
    """Validate ep_len [E]; return it as int64."""
    _check_kind(source, "ep_len", ep_len, _INT_KINDS, "an integer", 1)
    if ep_len.shape[0] == 0:
        raise demo_error(source, "ep_len", "at least one episode", "0 episodes")
    short = np.flatnonzero(ep_len < 1)
    if short.size:
        i = int(short[0])
        raise demo_error(source, "ep_len", ">= 1 steps", f"{int(ep_len[i])} (empty episode)", episode=i)
    return ep_len.astype(np.int64)


def _check_float(source: str, field: str, arr: np.ndarray, ndim: int, rows: int) -> np.ndarray:
    """Validate a numeric array of `ndim` dims with `rows` rows; return it as float32."""
    _check_kind(source, field, arr, _NUMERIC_KINDS, "a numeric", ndim)
    if arr.shape[0] != rows:
        raise demo_error(source, field, f"{rows} rows", f"{arr.shape[0]} (length mismatch)")
    if ndim == 2 and arr.shape[1] < 1:
        raise demo_error(source, field, "at least 1 column", f"shape {arr.shape}")
    with np.errstate(over="ignore"):  # float64 overflow becomes inf, which _check_finite then reports
        return arr.astype(np.float32)


def _check_terminated(source: str, terminated: np.ndarray, episodes: int) -> np.ndarray:
    """Validate terminated [E] bool."""
    _check_kind(source, "terminated", terminated, "b", "a bool", 1)
    if terminated.shape[0] != episodes:
        raise demo_error(source, "terminated", f"{episodes} entries", f"{terminated.shape[0]} (length mismatch)")
    return terminated


def _check_finite(source: str, field: str, arr: np.ndarray, rows_per_episode: np.ndarray) -> None:
    """Raise naming the first episode with a NaN/Inf in arr; rows_per_episode [E] maps rows to episodes."""
    row_ok = np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1)
    if row_ok.all():
        return
    row = int(np.flatnonzero(~row_ok)[0])
    episode = int(np.searchsorted(np.cumsum(rows_per_episode), row, side="right"))
    values = arr[row].ravel()
    bad = values[~np.isfinite(values)][0]
    within = row - int(episode_starts(rows_per_episode)[episode])
    raise demo_error(source, field, "finite values", f"{bad} at row {row} (row {within} of the episode)", episode)


def _check_expected(source: str, demos: Demonstrations, obs_dim, act_dim, env) -> None:
    """Raise if the demos do not match the env/dims the caller expects (None: no expectation)."""
    if env is not None and demos.env != env:
        raise demo_error(source, "env", f"'{env}'", f"'{demos.env}'")
    if obs_dim is not None and demos.obs_dim != obs_dim:
        raise demo_error(source, "obs", f"obs_dim {obs_dim}", f"obs_dim {demos.obs_dim}")
    if act_dim is not None and demos.act_dim != act_dim:
        raise demo_error(source, "act", f"act_dim {act_dim}", f"act_dim {demos.act_dim}")


def _check_one_hot(source: str, act: np.ndarray, ep_len: np.ndarray) -> None:
    """Discrete envs: raise naming the first episode whose act row is not one-hot (one 1, zeros elsewhere)."""
    row_ok = ((act == 0) | (act == 1)).all(axis=1) & ((act == 1).sum(axis=1) == 1)
    if row_ok.all():
        return
    row = int(np.flatnonzero(~row_ok)[0])
    episode = int(np.searchsorted(np.cumsum(ep_len), row, side="right"))
    within = row - int(episode_starts(ep_len)[episode])
    shown = np.array2string(act[row], precision=3, separator=", ", max_line_width=10**6, threshold=12)
    raise demo_error(source, "act", f"one-hot rows of length {act.shape[1]} (discrete env)",
                 f"{shown} at row {row} (row {within} of the episode)", episode)


def validate(source: str, raw: dict, obs_dim=None, act_dim=None, env=None, discrete=False) -> Demonstrations:
    """Check every rule of the format on raw arrays (all KEYS present) and build Demonstrations."""
    env_name = _check_header(source, raw)
    ep_len = _check_ep_len(source, raw["ep_len"])
    steps, episodes = int(ep_len.sum()), int(ep_len.shape[0])
    demos = Demonstrations(
        env=env_name,
        obs=_check_float(source, "obs", raw["obs"], 2, steps + episodes),
        act=_check_float(source, "act", raw["act"], 2, steps),
        rew=_check_float(source, "rew", raw["rew"], 1, steps),
        ep_len=ep_len,
        terminated=_check_terminated(source, raw["terminated"], episodes),
    )
    # Env and dims before finiteness: a file for the wrong env is the more fundamental mistake.
    _check_expected(source, demos, obs_dim, act_dim, env)
    _check_finite(source, "obs", demos.obs, ep_len + 1)
    _check_finite(source, "act", demos.act, ep_len)
    _check_finite(source, "rew", demos.rew, ep_len)
    if discrete:
        _check_one_hot(source, demos.act, ep_len)
    return demos



def check_episode(source: str, i: int, episode, dims: tuple[int, int] | None):
    """Check one (obs [L+1, do], act [L, da], rew [L], terminated) tuple; return it as numpy arrays."""
    obs, act, rew, terminated = episode
    obs, act, rew = np.asarray(obs), np.asarray(act), np.asarray(rew)
    for field, arr, ndim in (("obs", obs, 2), ("act", act, 2), ("rew", rew, 1)):
        if arr.ndim != ndim:
            raise demo_error(source, field, f"a {ndim}-d array", f"shape {arr.shape}", episode=i)
    steps = act.shape[0]
    if obs.shape[0] != steps + 1:
        raise demo_error(source, "obs", f"{steps + 1} rows (len(act) + 1)", f"{obs.shape[0]}", episode=i)
    if rew.shape[0] != steps:
        raise demo_error(source, "rew", f"{steps} entries (len(act))", f"{rew.shape[0]}", episode=i)
    # Checked here rather than left to np.concatenate so that the message names the episode.
    if dims is not None and (obs.shape[1], act.shape[1]) != dims:
        found = f"(obs_dim, act_dim) {(obs.shape[1], act.shape[1])}"
        raise demo_error(source, "obs" if obs.shape[1] != dims[0] else "act", f"{dims} as episode 0", found, i)
    return obs, act, rew, bool(terminated)

