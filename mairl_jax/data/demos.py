"""Expert demonstration files: `load` / `save` (format 1: `data.format`; its rules: `data.checks`), flat
transitions for the discriminator (`to_transitions`, `sample`). The command line is `mairl_jax.data.cli`.

`load` validates everything and raises `DemoError` with a one-line message of the form
"<file>: episode <i>, field '<f>': expected <X>, found <Y>". `load(..., discrete=True)` (the env takes one-hot
actions, `EnvSpec.discrete`) also requires every `act` row to be one-hot.

"""
from __future__ import annotations

import contextlib
import os
import uuid
import zipfile
import zlib
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mairl_jax.data.checks import check_episode, validate
from mairl_jax.data.format import FORMAT_VERSION, KEYS, DemoError, Demonstrations, demo_error, to_raw
from mairl_jax.types import Transitions

# Everything that numpy/zipfile/zlib raise for damaged bytes; converted to DemoError at the boundary.
_CORRUPT_ERRORS = (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error)


def from_episodes(env: str, episodes: Sequence[tuple]) -> Demonstrations:
    """Demonstrations from a list of (obs [L+1, obs_dim], act [L, act_dim], rew [L], terminated: bool).

    Raises DemoError (source '<from_episodes>') under the same rules as `load`.
    """
    source = "<from_episodes>"
    if len(episodes) == 0:
        raise demo_error(source, "ep_len", "at least one episode", "0 episodes")
    parts, dims = [], None
    for i, episode in enumerate(episodes):
        parts.append(check_episode(source, i, episode, dims))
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
    return validate(source, raw)


def from_expert(episodes) -> Demonstrations:
    """Demonstrations from what an env's built-in expert returns (`env.generate_demos`: an envs.base.Episodes, the
    same arrays and layout); validated as `load` validates a file (source '<generate_demos>')."""
    return validate("<generate_demos>", to_raw(episodes))


def save(path, demos: Demonstrations) -> None:
    """Write demos to `path` exactly (no suffix appended) as a compressed format-1 npz.

    Validates first, so that save never writes a file that `load` would refuse. The write is atomic: a
    temporary file in the same directory, fsynced, then os.replace, so a crash never leaves a partial file.
    """
    path = os.fspath(path)
    demos = validate(f"{path} (not written)", to_raw(demos))  # also casts to the canonical dtypes
    directory, name = os.path.split(os.path.abspath(path))
    tmp = os.path.join(directory, f".{name}.{uuid.uuid4().hex}.tmp")
    try:
        # open(..., "xb") rather than mkstemp: mkstemp's 0600 mode would make shared demo files unreadable.
        with open(tmp, "xb") as f:
            np.savez_compressed(f, **to_raw(demos))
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
            raise demo_error(source, key, "a plain array", "an object array (pickled payload refused)") from None
        raise demo_error(source, key, "a readable array", f"corrupt data ({type(exc).__name__}: {exc})") from None
    except _CORRUPT_ERRORS as exc:
        raise demo_error(source, key, "a readable array", f"corrupt data ({type(exc).__name__}: {exc})") from None


def _read_npz(source: str) -> dict:
    """The arrays of KEYS from the npz at `source`; DemoError for a missing, foreign or damaged file."""
    try:
        if not os.path.isfile(source):
            found = "a directory" if os.path.isdir(source) else "no such file"
            raise demo_error(source, None, "an existing .npz file", found)
        if not zipfile.is_zipfile(source):
            raise demo_error(source, None, "a numpy .npz (zip) archive", _describe_non_zip(source))
        with np.load(source, allow_pickle=False) as npz:
            for key in KEYS:
                if key not in npz.files:
                    raise demo_error(source, key, "the key to be present", f"keys {sorted(npz.files)}")
            return {key: _read_member(source, npz, key) for key in KEYS}
    except _CORRUPT_ERRORS as exc:
        if isinstance(exc, DemoError):  # DemoError is a ValueError; pass ours through untouched
            raise
        raise demo_error(source, None, "a readable .npz archive", f"{type(exc).__name__}: {exc}") from None


def load(path, obs_dim: int | None = None, act_dim: int | None = None, env: str | None = None,
         discrete: bool = False) -> Demonstrations:
    """Read and validate a format-1 demonstration file.

    obs_dim / act_dim / env: when given, the file must match them. discrete: every act row must be one-hot. Returns obs/act/rew as float32, ep_len as
    int64, terminated as bool. Raises DemoError (one-line message) for any violation of the format.
    """
    source = os.fspath(path)
    return validate(source, _read_npz(source), obs_dim=obs_dim, act_dim=act_dim, env=env, discrete=discrete)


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


def digest(demos: Demonstrations) -> str:
    """16 hex digits of a content hash of the episodes (obs, act, rew, ep_len, terminated): written into every
    run's summary.json, so results trained on different demonstrations of one env can be told apart."""
    from mairl_jax.store.digest import state_digest

    return state_digest((demos.obs, demos.act, demos.rew, demos.ep_len, demos.terminated))[:16]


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
