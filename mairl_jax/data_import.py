"""Demonstrations from other libraries -> our format-1 npz (mairl_jax.demo_format), validated like our own files.

    python -m mairl_jax.data import imitation SRC OUT.npz --env NAME [--terminal auto|termination|truncation]
    python -m mairl_jax.data import minari SRC OUT.npz --env NAME

Sources (read without their libraries where the format allows; the optional packages are imported lazily):
- HumanCompatibleAI `imitation` (`imitation.data.serialize.save`): a HuggingFace `datasets` directory
  (imitation >= 1.0; needs the `datasets` package) with one row per trajectory: obs [L+1, do], acts [L, da],
  infos [L] (jsonpickle strings), terminal (bool), rews [L] (TrajectoryWithRew); or the older npz (keys obs, acts,
  infos, terminal, indices[, rews]; trajectories concatenated, `indices` the split points of `acts`). Its pickled
  `infos` are never read, and pickle files are refused. imitation's `terminal` marks a finished episode, time limits
  included, so `--terminal auto` takes the last step's info "TimeLimit.truncated" (readable in the datasets form);
  where infos are unreadable, say which one it is with --terminal.
- Minari HDF5 (a dataset directory with data/main_data.hdf5, or that file; needs `h5py`): groups episode_<i> with
  observations [L+1, do], actions [L, da], rewards [L], terminations [L], truncations [L]. Flat Box spaces only.
Missing rewards are written as 0 (our `rew` is only used to report returns), with a note on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np

from mairl_jax import data
from mairl_jax.demo_checks import validate
from mairl_jax.demo_format import DemoError, Demonstrations, to_raw

TERMINAL_CHOICES = ("auto", "termination", "truncation")


class ImportFailure(ValueError):
    """A source that cannot be converted; the message is one line."""


def _optional(module: str, what: str):
    """Import an optional package or fail with one line naming it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportFailure(f"{what} needs the '{module}' package, which is not installed (pip install {module})") from None


# --- imitation ------------------------------------------------------------------------------------------------------
def _truncated_by_info(info) -> bool | None:
    """The "TimeLimit.truncated" flag of one jsonpickle-encoded info string (plain JSON: parsed, never decoded into
    objects), or None if it is not there."""
    try:
        value = json.loads(info) if isinstance(info, (str, bytes)) else info
    except (TypeError, ValueError):
        return None
    return bool(value["TimeLimit.truncated"]) if isinstance(value, dict) and "TimeLimit.truncated" in value else None


def _imitation_terminated(source: str, i: int, terminal: bool, last_info, mode: str) -> bool:
    """Our `terminated` for trajectory i from imitation's `terminal` flag, its last info and --terminal."""
    if not terminal:
        return False  # a fragment without the episode's end: a truncation for us
    if mode != "auto":
        return mode == "termination"
    truncated = _truncated_by_info(last_info)
    if truncated is None:
        raise ImportFailure(f"{source}: trajectory {i}: imitation's 'terminal' does not tell a time limit from a "
                            "termination and its infos do not say; pass --terminal termination or --terminal truncation")
    return not truncated


def _imitation_npz(source: str) -> list[dict]:
    """Trajectories {obs, acts, terminal, rews|None, last_info: None} of imitation's old npz (infos not read)."""
    if not zipfile.is_zipfile(source):
        raise ImportFailure(f"{source}: not an npz archive or a datasets directory (pickle files are refused)")
    with np.load(source, allow_pickle=False) as npz:
        missing = [k for k in ("obs", "acts", "terminal", "indices") if k not in npz.files]
        if missing:
            raise ImportFailure(f"{source}: imitation npz without key(s) {missing}; found {sorted(npz.files)}")
        try:
            obs, acts, terminal, idx = (npz[k] for k in ("obs", "acts", "terminal", "indices"))
            rews = npz["rews"] if "rews" in npz.files else None
        except ValueError as exc:  # an object array where a plain one belongs
            raise ImportFailure(f"{source}: {' '.join(str(exc).split())}") from None
    idx = idx.astype(np.int64)
    obs_parts = np.split(obs, idx + np.arange(len(idx)) + 1)
    act_parts = np.split(acts, idx)
    rew_parts = np.split(rews, idx) if rews is not None else [None] * len(act_parts)
    if not len(obs_parts) == len(act_parts) == len(terminal):
        raise ImportFailure(f"{source}: {len(act_parts)} trajectories by 'indices' but {len(terminal)} 'terminal' flags")
    return [{"obs": o, "acts": a, "terminal": bool(t), "rews": r, "last_info": None}
            for o, a, t, r in zip(obs_parts, act_parts, terminal, rew_parts)]


def _imitation_dataset(source: str) -> list[dict]:
    """Trajectories of imitation's HuggingFace datasets directory (needs `datasets`)."""
    datasets = _optional("datasets", "an imitation datasets directory")
    ds = datasets.load_from_disk(source)
    out = []
    for row in ds:
        infos = row.get("infos") or [None]
        out.append({"obs": np.asarray(row["obs"]), "acts": np.asarray(row["acts"]), "terminal": bool(row["terminal"]),
                    "rews": np.asarray(row["rews"]) if row.get("rews") is not None else None, "last_info": infos[-1]})
    return out


def read_imitation(source: str, terminal: str = "auto") -> list[tuple]:
    """imitation trajectories at `source` -> episodes [(obs [L+1, do], act [L, da], rew [L] | None, terminated)]."""
    trajs = _imitation_dataset(source) if os.path.isdir(source) else _imitation_npz(source)
    return [(t["obs"], t["acts"], t["rews"], _imitation_terminated(source, i, t["terminal"], t["last_info"], terminal))
            for i, t in enumerate(trajs)]


# --- Minari ---------------------------------------------------------------------------------------------------------
def _minari_file(source: str) -> Path:
    """The main_data.hdf5 of a Minari dataset directory (or the file itself)."""
    p = Path(source)
    for candidate in (p, p / "data" / "main_data.hdf5", p / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    if p.is_dir() and (any(p.glob("**/*.arrow")) or any(p.glob("data/episode_*"))):
        raise ImportFailure(f"{source}: a Minari dataset in the arrow format; only the HDF5 format is supported")
    raise ImportFailure(f"{source}: no Minari main_data.hdf5 there")


def read_minari(source: str) -> list[tuple]:
    """Minari HDF5 episodes -> [(obs [L+1, do], act [L, da], rew [L], terminated)] in episode-id order."""
    path = _minari_file(source)
    h5py = _optional("h5py", "a Minari HDF5 dataset")
    episodes = []
    with h5py.File(path, "r") as f:
        names = sorted((k for k in f.keys() if k.startswith("episode_")), key=lambda k: int(k.split("_", 1)[1]))
        if not names:
            raise ImportFailure(f"{path}: no episode_<i> groups")
        for name in names:
            g = f[name]
            for key in ("observations", "actions", "rewards", "terminations", "truncations"):
                if key not in g:
                    raise ImportFailure(f"{path}: {name} has no '{key}'")
                if not hasattr(g[key], "shape"):
                    raise ImportFailure(f"{path}: {name}/{key} is a group (Dict/Tuple space); only flat Box spaces")
            read = lambda key: np.asarray(g[key][()])
            term, trunc = read("terminations"), read("truncations")
            episodes.append((read("observations"), read("actions"), read("rewards"),
                             bool(term[-1]) and not bool(trunc[-1]) if len(term) else False))
    return episodes


# --- conversion -----------------------------------------------------------------------------------------------------
def to_demonstrations(env: str, episodes: Sequence[tuple], expected: dict | None = None,
                      source: str = "<import>") -> Demonstrations:
    """Episodes [(obs, act, rew | None, terminated)] -> validated Demonstrations (our rules; with `expected` =
    {obs_dim, act_dim, env, discrete} also the env's sizes). Raises DemoError with the one-line message."""
    missing = sum(r is None for _, a, r, _ in episodes)
    if missing:
        print(f"note: {missing} episode(s) without rewards: rew written as 0", file=sys.stderr)
    eps = [(np.asarray(o, np.float32), _as_2d(np.asarray(a, np.float32)),
            np.zeros(len(a), np.float32) if r is None else np.asarray(r, np.float32), bool(t)) for o, a, r, t in episodes]
    demos = data.from_episodes(env, eps)
    return validate(source, to_raw(demos), **(expected or {}))


def _as_2d(act: np.ndarray) -> np.ndarray:
    return act[:, None] if act.ndim == 1 else act


def _expected(env: str) -> dict:
    """load()'s expectations for a registered env (obs/act sizes, discrete), one line if it cannot be built."""
    try:
        from envs import registry

        spec = registry.make(env).spec
    except Exception as exc:  # unknown env, missing optional dependency
        raise ImportFailure(" ".join(f"--env '{env}': {exc}".splitlines())) from None
    return {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "env": env, "discrete": spec.discrete}


def convert(kind: str, source: str, out: str, env: str, terminal: str = "auto") -> dict:
    """Read `source` (kind imitation | minari), validate for `env`, write `out`; returns data.summary of the file."""
    if not os.path.exists(source):
        raise ImportFailure(f"{source}: no such file or directory")
    episodes = read_imitation(source, terminal) if kind == "imitation" else read_minari(source)
    demos = to_demonstrations(env, episodes, _expected(env), source)
    data.save(out, demos)
    return data.summary(data.load(out, env=env))


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m mairl_jax.data import ...`: 0 written, 2 bad input (one `error:` line on stderr)."""
    p = argparse.ArgumentParser(prog="python -m mairl_jax.data import", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=("imitation", "minari"))
    p.add_argument("source", help="imitation: datasets directory or npz; minari: dataset directory or main_data.hdf5")
    p.add_argument("out", help="our .npz to write")
    p.add_argument("--env", required=True, help="registered env the demonstrations belong to (sizes checked)")
    p.add_argument("--terminal", choices=TERMINAL_CHOICES, default="auto",
                   help="imitation: what its `terminal` flag means (auto: the infos' TimeLimit.truncated)")
    args = p.parse_args(argv)
    try:
        summary = convert(args.kind, args.source, args.out, args.env, args.terminal)
    except (ImportFailure, DemoError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(json.dumps(summary, allow_nan=False))
    return 0
