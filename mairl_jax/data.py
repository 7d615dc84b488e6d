"""Expert demonstrations: the on-disk format, strict loading, flat transitions, and an `inspect` CLI.

File format, version 1
----------------------
A `.npz` archive written with `np.savez_compressed` and read with `allow_pickle=False`. Keys:

    format_version  int scalar, 1
    env             0-d unicode string array: the env name, e.g. 'gridworld', 'halfcheetah'
    ep_len          int64 [E]: steps of each episode, each >= 1
    obs             float32 [sum(ep_len) + E, obs_dim]: episode i contributes ep_len[i] + 1 observations
                    s_0 .. s_L; episodes are concatenated in order
    act             float32 [sum(ep_len), act_dim]: for discrete envs each row is one-hot of length act_dim
    rew             float32 [sum(ep_len)]: true env reward of each step (only used for reporting returns)
    terminated      bool [E]: True if the episode ended by termination, False if by truncation (time limit)

Observations are stored per episode with the final s_L included, so that the true s_{t+1} of the last step is
available: the AIRL shaping term needs it, and a time-limit truncation must not be mistaken for a terminal state.
Keys beyond these are ignored (and never read, so they cannot smuggle a pickle in).

`load(..., discrete=True)` (the env takes one-hot actions, `EnvSpec.discrete`) also requires every `act` row to
be one-hot: exactly one 1 and zeros elsewhere.

`load` validates all of the above and raises `DemoError` with a one-line message of the form
"<file>: episode <i>, field '<f>': expected <X>, found <Y>" (the episode part only where it applies; the
field part is left out for problems with the archive as a whole).

CLI: `python -m mairl_jax.data inspect FILE [--env NAME]` prints `summary()` as one line of JSON (exit 0), or
one line `error: <message>` on stderr (exit 2).
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import uuid
import zipfile
import zlib
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mairl_jax.types import Transitions

FORMAT_VERSION = 1
KEYS = ("format_version", "env", "ep_len", "obs", "act", "rew", "terminated")

_INT_KINDS = "iu"
_NUMERIC_KINDS = "iuf"
# Everything that numpy/zipfile/zlib raise for damaged bytes; converted to DemoError at the boundary.
_CORRUPT_ERRORS = (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error)


class DemoError(ValueError):
    """Malformed demonstrations. The message is one line naming the source, field and expected vs found."""


def _error(source: str, field: str | None, expected: str, found: str, episode: int | None = None) -> DemoError:
    """Build a DemoError with the project's one-line message format."""
    where = []
    if episode is not None:
        where.append(f"episode {episode}")
    if field is not None:
        where.append(f"field '{field}'")
    prefix = f"{source}: " + (", ".join(where) + ": " if where else "")
    # Messages of wrapped exceptions may span lines; callers rely on exactly one line.
    return DemoError(" ".join((prefix + f"expected {expected}, found {found}").splitlines()))


def _starts(lengths: np.ndarray) -> np.ndarray:
    """[E] offset of each episode's first row, given [E] rows per episode."""
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)


@dataclasses.dataclass(frozen=True, eq=False)  # eq=False: == on numpy fields would be ambiguous
class Demonstrations:
    """Expert episodes as numpy arrays, laid out exactly as in the file (see the module docstring).

    env: env name.
    obs: float32 [sum(ep_len) + E, obs_dim], s_0..s_L of each episode, concatenated.
    act: float32 [sum(ep_len), act_dim].
    rew: float32 [sum(ep_len)].
    ep_len: int64 [E], each >= 1.
    terminated: bool [E].
    """

    env: str
    obs: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    ep_len: np.ndarray
    terminated: np.ndarray

    @property
    def num_episodes(self) -> int:
        """E."""
        return int(self.ep_len.shape[0])

    @property
    def num_steps(self) -> int:
        """sum(ep_len): the number of transitions."""
        return int(self.ep_len.sum())

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.act.shape[1])

    def episode(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Episode i (negative counts from the end) as (obs [L+1, obs_dim], act [L, act_dim], rew [L])."""
        i = range(self.num_episodes)[i]  # normalises negatives and raises IndexError when out of range
        a0 = int(_starts(self.ep_len)[i])
        o0 = a0 + i  # every earlier episode has one more observation than steps
        steps = int(self.ep_len[i])
        return self.obs[o0 : o0 + steps + 1], self.act[a0 : a0 + steps], self.rew[a0 : a0 + steps]

    def returns(self) -> np.ndarray:
        """[E] float64: undiscounted sum of rew over each episode."""
        return np.add.reduceat(self.rew.astype(np.float64), _starts(self.ep_len))


# ---------------------------------------------------------------------------------------------------------------
# Validation: raw arrays (from a file or from episodes) -> Demonstrations, or DemoError.


def _check_kind(source: str, field: str, arr: np.ndarray, kinds: str, what: str, ndim: int) -> None:
    """Raise unless arr has a dtype kind in `kinds` and `ndim` dimensions."""
    if arr.dtype.kind not in kinds:
        raise _error(source, field, f"{what} dtype", f"dtype {arr.dtype}")
    if arr.ndim != ndim:
        raise _error(source, field, f"a {ndim}-d array", f"shape {arr.shape}")


def _check_header(source: str, raw: dict) -> str:
    """Validate format_version and env; return the env name."""
    version = raw["format_version"]
    _check_kind(source, "format_version", version, _INT_KINDS, "an integer", 0)
    if int(version) != FORMAT_VERSION:
        raise _error(source, "format_version", str(FORMAT_VERSION), str(int(version)))
    _check_kind(source, "env", raw["env"], "U", "a unicode string", 0)
    env = str(raw["env"])
    if not env:
        raise _error(source, "env", "a non-empty env name", "''")
    return env


def _check_ep_len(source: str, ep_len: np.ndarray) -> np.ndarray:
    """Validate ep_len [E]; return it as int64."""
    _check_kind(source, "ep_len", ep_len, _INT_KINDS, "an integer", 1)
    if ep_len.shape[0] == 0:
        raise _error(source, "ep_len", "at least one episode", "0 episodes")
    short = np.flatnonzero(ep_len < 1)
    if short.size:
        i = int(short[0])
        raise _error(source, "ep_len", ">= 1 steps", f"{int(ep_len[i])} (empty episode)", episode=i)
    return ep_len.astype(np.int64)


def _check_float(source: str, field: str, arr: np.ndarray, ndim: int, rows: int) -> np.ndarray:
    """Validate a numeric array of `ndim` dims with `rows` rows; return it as float32."""
    _check_kind(source, field, arr, _NUMERIC_KINDS, "a numeric", ndim)
    if arr.shape[0] != rows:
        raise _error(source, field, f"{rows} rows", f"{arr.shape[0]} (length mismatch)")
    if ndim == 2 and arr.shape[1] < 1:
        raise _error(source, field, "at least 1 column", f"shape {arr.shape}")
    with np.errstate(over="ignore"):  # float64 overflow becomes inf, which _check_finite then reports
        return arr.astype(np.float32)


def _check_terminated(source: str, terminated: np.ndarray, episodes: int) -> np.ndarray:
    """Validate terminated [E] bool."""
    _check_kind(source, "terminated", terminated, "b", "a bool", 1)
    if terminated.shape[0] != episodes:
        raise _error(source, "terminated", f"{episodes} entries", f"{terminated.shape[0]} (length mismatch)")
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
    within = row - int(_starts(rows_per_episode)[episode])
    raise _error(source, field, "finite values", f"{bad} at row {row} (row {within} of the episode)", episode)


def _check_expected(source: str, demos: Demonstrations, obs_dim, act_dim, env) -> None:
    """Raise if the demos do not match the env/dims the caller expects (None: no expectation)."""
    if env is not None and demos.env != env:
        raise _error(source, "env", f"'{env}'", f"'{demos.env}'")
    if obs_dim is not None and demos.obs_dim != obs_dim:
        raise _error(source, "obs", f"obs_dim {obs_dim}", f"obs_dim {demos.obs_dim}")
    if act_dim is not None and demos.act_dim != act_dim:
        raise _error(source, "act", f"act_dim {act_dim}", f"act_dim {demos.act_dim}")


def _check_one_hot(source: str, act: np.ndarray, ep_len: np.ndarray) -> None:
    """Discrete envs: raise naming the first episode whose act row is not one-hot (one 1, zeros elsewhere)."""
    row_ok = ((act == 0) | (act == 1)).all(axis=1) & ((act == 1).sum(axis=1) == 1)
    if row_ok.all():
        return
    row = int(np.flatnonzero(~row_ok)[0])
    episode = int(np.searchsorted(np.cumsum(ep_len), row, side="right"))
    within = row - int(_starts(ep_len)[episode])
    shown = np.array2string(act[row], precision=3, separator=", ", max_line_width=10**6, threshold=12)
    raise _error(source, "act", f"one-hot rows of length {act.shape[1]} (discrete env)",
                 f"{shown} at row {row} (row {within} of the episode)", episode)


def _validate(source: str, raw: dict, obs_dim=None, act_dim=None, env=None, discrete=False) -> Demonstrations:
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


def _to_raw(demos: Demonstrations) -> dict:
    """The arrays of the file, in their canonical dtypes."""
    return {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "env": np.array(demos.env, dtype=np.str_),
        "ep_len": np.asarray(demos.ep_len),
        "obs": np.asarray(demos.obs),
        "act": np.asarray(demos.act),
        "rew": np.asarray(demos.rew),
        "terminated": np.asarray(demos.terminated),
    }


# ---------------------------------------------------------------------------------------------------------------
# Building, saving, loading.


def _episode_arrays(source: str, i: int, episode, dims: tuple[int, int] | None):
    """Check one (obs [L+1, do], act [L, da], rew [L], terminated) tuple; return it as numpy arrays."""
    obs, act, rew, terminated = episode
    obs, act, rew = np.asarray(obs), np.asarray(act), np.asarray(rew)
    for field, arr, ndim in (("obs", obs, 2), ("act", act, 2), ("rew", rew, 1)):
        if arr.ndim != ndim:
            raise _error(source, field, f"a {ndim}-d array", f"shape {arr.shape}", episode=i)
    steps = act.shape[0]
    if obs.shape[0] != steps + 1:
        raise _error(source, "obs", f"{steps + 1} rows (len(act) + 1)", f"{obs.shape[0]}", episode=i)
    if rew.shape[0] != steps:
        raise _error(source, "rew", f"{steps} entries (len(act))", f"{rew.shape[0]}", episode=i)
    # Checked here rather than left to np.concatenate so that the message names the episode.
    if dims is not None and (obs.shape[1], act.shape[1]) != dims:
        found = f"(obs_dim, act_dim) {(obs.shape[1], act.shape[1])}"
        raise _error(source, "obs" if obs.shape[1] != dims[0] else "act", f"{dims} as episode 0", found, i)
    return obs, act, rew, bool(terminated)


def from_episodes(env: str, episodes: Sequence[tuple]) -> Demonstrations:
    """Demonstrations from a list of (obs [L+1, obs_dim], act [L, act_dim], rew [L], terminated: bool).

    Raises DemoError (source '<from_episodes>') under the same rules as `load`.
    """
    source = "<from_episodes>"
    if len(episodes) == 0:
        raise _error(source, "ep_len", "at least one episode", "0 episodes")
    parts, dims = [], None
    for i, episode in enumerate(episodes):
        parts.append(_episode_arrays(source, i, episode, dims))
        dims = (parts[0][0].shape[1], parts[0][1].shape[1])
    obs, act, rew, terminated = zip(*parts)
    raw = {
        "format_version": np.array(FORMAT_VERSION),
        "env": np.array(env, dtype=np.str_),
        "ep_len": np.array([a.shape[0] for a in act], dtype=np.int64),
        "obs": np.concatenate(obs),
        "act": np.concatenate(act),
        "rew": np.concatenate(rew),
        "terminated": np.array(terminated, dtype=bool),
    }
    return _validate(source, raw)


def save(path, demos: Demonstrations) -> None:
    """Write demos to `path` exactly (no suffix appended) as a compressed format-1 npz.

    Validates first, so that save never writes a file that `load` would refuse. The write is atomic: a
    temporary file in the same directory, fsynced, then os.replace, so a crash never leaves a partial file.
    """
    path = os.fspath(path)
    demos = _validate(f"{path} (not written)", _to_raw(demos))  # also casts to the canonical dtypes
    directory, name = os.path.split(os.path.abspath(path))
    tmp = os.path.join(directory, f".{name}.{uuid.uuid4().hex}.tmp")
    try:
        # open(..., "xb") rather than mkstemp: mkstemp's 0600 mode would make shared demo files unreadable.
        with open(tmp, "xb") as f:
            np.savez_compressed(f, **_to_raw(demos))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _describe_non_zip(path: str) -> str:
    """What a file that is not a zip archive looks like, for the error message."""
    with open(path, "rb") as f:
        head = f.read(6)
    if not head:
        return "an empty file"
    if head.startswith(b"PK"):
        return "a truncated or corrupt zip archive (no central directory)"
    if head.startswith(b"\x93NUMPY"):
        return "a single-array .npy file"
    return "a file that is not a zip archive"


def _read_member(source: str, npz, key: str) -> np.ndarray:
    """Read one array of an open npz, converting every failure into a DemoError naming the key."""
    try:
        return npz[key]
    except ValueError as exc:
        # allow_pickle=False makes numpy refuse object arrays with a ValueError that mentions allow_pickle.
        if "allow_pickle" in str(exc):
            raise _error(source, key, "a plain array", "an object array (pickled payload refused)") from None
        raise _error(source, key, "a readable array", f"corrupt data ({type(exc).__name__}: {exc})") from None
    except _CORRUPT_ERRORS as exc:
        raise _error(source, key, "a readable array", f"corrupt data ({type(exc).__name__}: {exc})") from None


def _read_npz(source: str) -> dict:
    """The arrays of KEYS from the npz at `source`; DemoError for a missing, foreign or damaged file."""
    try:
        if not os.path.isfile(source):
            found = "a directory" if os.path.isdir(source) else "no such file"
            raise _error(source, None, "an existing .npz file", found)
        if not zipfile.is_zipfile(source):
            raise _error(source, None, "a numpy .npz (zip) archive", _describe_non_zip(source))
        with np.load(source, allow_pickle=False) as npz:
            for key in KEYS:
                if key not in npz.files:
                    raise _error(source, key, "the key to be present", f"keys {sorted(npz.files)}")
            return {key: _read_member(source, npz, key) for key in KEYS}
    except _CORRUPT_ERRORS as exc:
        if isinstance(exc, DemoError):  # DemoError is a ValueError; pass ours through untouched
            raise
        raise _error(source, None, "a readable .npz archive", f"{type(exc).__name__}: {exc}") from None


def load(path, obs_dim: int | None = None, act_dim: int | None = None, env: str | None = None,
         discrete: bool = False) -> Demonstrations:
    """Read and validate a format-1 demonstration file.

    obs_dim / act_dim / env: when given, the file must match them. discrete: every act row must be one-hot. Returns obs/act/rew as float32, ep_len as
    int64, terminated as bool. Raises DemoError (one-line message) for any violation of the format.
    """
    source = os.fspath(path)
    return _validate(source, _read_npz(source), obs_dim=obs_dim, act_dim=act_dim, env=env, discrete=discrete)


def summary(demos: Demonstrations) -> dict:
    """{"env", "episodes", "steps", "obs_dim", "act_dim", "return_mean", "return_std"} (population std)."""
    returns = demos.returns()
    return {
        "env": demos.env,
        "episodes": demos.num_episodes,
        "steps": demos.num_steps,
        "obs_dim": demos.obs_dim,
        "act_dim": demos.act_dim,
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
    }


# ---------------------------------------------------------------------------------------------------------------
# Flat transitions for the discriminator.


# The expert batch is the project-wide transition container (obs [M,do], act [M,da], next_obs [M,do], term [M]).
ExpertTransitions = Transitions


def to_transitions(demos: Demonstrations) -> ExpertTransitions:
    """Flatten demos into (s_t, a_t, s_{t+1}, term) rows, M = demos.num_steps."""
    obs_ends = np.cumsum(demos.ep_len + 1)  # one past each episode's s_L
    is_last = np.zeros(demos.obs.shape[0], dtype=bool)
    is_last[obs_ends - 1] = True  # s_L has no successor: not an s_t
    is_first = np.zeros(demos.obs.shape[0], dtype=bool)
    is_first[obs_ends - (demos.ep_len + 1)] = True  # s_0 is nobody's successor: not an s_{t+1}
    term = np.zeros(demos.num_steps, dtype=np.float32)
    # Truncated episodes keep term 0 on their last step: the state after a time limit is not terminal.
    term[np.cumsum(demos.ep_len) - 1] = demos.terminated
    return ExpertTransitions(
        obs=jnp.asarray(demos.obs[~is_last]),
        act=jnp.asarray(demos.act),
        next_obs=jnp.asarray(demos.obs[~is_first]),
        term=jnp.asarray(term),
    )


def sample(key: jax.Array, transitions: ExpertTransitions, n: int) -> ExpertTransitions:
    """n rows drawn uniformly with replacement; every field [n, ...]. Jittable with n static."""
    idx = jax.random.randint(key, (n,), 0, transitions.obs.shape[0])
    return jax.tree_util.tree_map(lambda x: x[idx], transitions)


# ---------------------------------------------------------------------------------------------------------------
# CLI.


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m mairl_jax.data", description="Expert demonstration files.")
    commands = parser.add_subparsers(dest="command", required=True)
    inspect = commands.add_parser("inspect", help="validate a file and print its summary as one line of JSON")
    inspect.add_argument("file", help="demonstration .npz file")
    inspect.add_argument("--env", default=None, help="registered env the file must match (name, obs/act dims)")
    return parser.parse_args(argv)


def _expected_for_env(name: str) -> dict:
    """load() keyword arguments that pin the file to registered env `name`; DemoError if it cannot be built."""
    try:
        from envs import registry  # lazy: only --env needs it, and env modules may pull in heavy dependencies

        spec = registry.make(name).spec
    except Exception as exc:  # unknown name, missing optional dependency, ...: all one line for the user
        raise DemoError(" ".join(f"--env '{name}': {exc}".splitlines())) from None
    return {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "env": name, "discrete": spec.discrete}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 invalid file or env)."""
    args = _parse_args(argv)
    try:
        expected = _expected_for_env(args.env) if args.env is not None else {}
        demos = load(args.file, **expected)
    except DemoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary(demos), allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
