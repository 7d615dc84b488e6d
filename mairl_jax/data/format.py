"""The expert demonstration format: `Demonstrations` (the arrays as laid out in a file) and `DemoError`.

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
Keys beyond these are ignored (and never read, so they cannot smuggle a pickle in). For discrete envs
(`EnvSpec.discrete`) every `act` row is one-hot.

The rules are checked by `data.checks.validate`; files are read and written by `data.load` / `data.save`.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from envs.base import Episodes

FORMAT_VERSION = 1
KEYS = ("format_version", "env", "ep_len", "obs", "act", "rew", "terminated")


class DemoError(ValueError):
    """Malformed demonstrations. The message is one line naming the source, field and expected vs found."""


def demo_error(source: str, field: str | None, expected: str, found: str, episode: int | None = None) -> DemoError:
    """Build a DemoError with the project's one-line message format."""
    where = []
    if episode is not None:
        where.append(f"episode {episode}")
    if field is not None:
        where.append(f"field '{field}'")
    prefix = f"{source}: " + (", ".join(where) + ": " if where else "")
    # Messages of wrapped exceptions may span lines; callers rely on exactly one line.
    return DemoError(" ".join((prefix + f"expected {expected}, found {found}").splitlines()))


def episode_starts(lengths: np.ndarray) -> np.ndarray:
    """[E] offset of each episode's first row, given [E] rows per episode."""
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)


@dataclasses.dataclass(frozen=True, eq=False)  # eq=False: == on numpy fields would be ambiguous
class Demonstrations(Episodes):
    """Expert episodes as numpy arrays, laid out exactly as in the file (see the module docstring): the fields,
    counts and returns of envs.base.Episodes, validated (data.checks; ep_len each >= 1).

    env: env name.
    obs: float32 [sum(ep_len) + E, obs_dim], s_0..s_L of each episode, concatenated.
    act: float32 [sum(ep_len), act_dim].
    rew: float32 [sum(ep_len)].
    ep_len: int64 [E], each >= 1.
    terminated: bool [E].
    """

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.act.shape[1])

    def episode(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Episode i (negative counts from the end) as (obs [L+1, obs_dim], act [L, act_dim], rew [L])."""
        i = range(self.num_episodes)[i]  # normalises negatives and raises IndexError when out of range
        a0 = int(episode_starts(self.ep_len)[i])
        o0 = a0 + i  # every earlier episode has one more observation than steps
        steps = int(self.ep_len[i])
        return self.obs[o0 : o0 + steps + 1], self.act[a0 : a0 + steps], self.rew[a0 : a0 + steps]



def to_raw(demos: Demonstrations) -> dict:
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

