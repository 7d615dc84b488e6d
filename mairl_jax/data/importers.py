"""Demonstrations from other libraries -> our format-1 npz (mairl_jax.data.format), validated like our own files.

    python -m mairl_jax.data import imitation SRC OUT.npz --env NAME [--terminal auto|termination|truncation]
    python -m mairl_jax.data import minari SRC OUT.npz --env NAME [--force-env] [--overwrite]

Sources (decoded in a child process, `mairl_jax.data.import_worker`; the reader packages are optional, `.[import]`):
- HumanCompatibleAI `imitation` (`imitation.data.serialize.save`): a HuggingFace `datasets` directory
  (imitation >= 1.0; read with `pyarrow`) with one row per trajectory: obs [L+1, do], acts [L, da], infos [L]
  (jsonpickle strings), terminal (bool), rews [L]; or the older npz (keys obs, acts, infos, terminal, indices[, rews];
  trajectories concatenated, `indices` the split points of `acts`). Pickled `infos` are never read, pickle files are
  refused. imitation's `terminal` marks a finished episode, time limits included, so `--terminal auto` takes the last
  step's info "TimeLimit.truncated" (SB3 sets it only where the step was not also a termination); where infos are
  unreadable, say which one it is with --terminal. imitation files name no env.
- Minari HDF5 (a dataset directory with data/main_data.hdf5, or that file; read with `h5py`): groups episode_<i> with
  observations [L+1, do], actions [L, da], rewards [L], terminations [L], truncations [L]. Flat Box spaces only. A last
  step both terminated and truncated is a termination (gymnasium's and SB3's semantics). The env id of its metadata
  (`env_spec` in metadata.json or the file's attrs) must be --env (GYM_IDS) unless --force-env.
Missing rewards are written as 0 (our `rew` is only used to report returns), with a note on stderr.

Reliability. Every failure is one `error:` line on stderr naming the user's paths, exit 2, nothing written: a reader
that raises, crashes (a segfault in pyarrow / HDF5 becomes "the reader crashed (signal 11)"), runs out of memory or
hangs costs one line. After decoding, checks that catch silent corruption (no checksums in arrow or HDF5): our format
rules (shapes, NaN / inf), the env's obs / act sizes, |values| <= MAX_ABS, episode lengths within the env's time
limit. Then a one-line warning where the source's physics are not ours (`physics_check`). OUT is written atomically
and an existing OUT is refused unless --overwrite.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from mairl_jax import data
from mairl_jax.data.checks import check_episode, validate
from mairl_jax.data.format import FORMAT_VERSION, DemoError, Demonstrations, demo_error, episode_starts

TERMINAL_CHOICES = ("auto", "termination", "truncation")
MAX_ABS = 1e6  # |obs|, |act|, |rew| beyond this are taken for damaged bytes (no simulator state is that large)
READ_TIMEOUT_S = 600.0

# gymnasium MuJoCo ids (namespace and -vN dropped, lower case, '_' / '-' removed) -> our registered env.
GYM_IDS = {"halfcheetah": "halfcheetah", "ant": "ant", "hopper": "hopper", "walker2d": "walker2d",
           "humanoid": "humanoid", "humanoidstandup": "humanoidstandup", "reacher": "reacher",
           "invertedpendulum": "inverted_pendulum", "inverteddoublependulum": "inverted_double_pendulum",
           "pusher": "pusher"}

# How gymnasium's MuJoCo models differ from ours (brax 0.14's assets and env constructors vs gymnasium's XML files).
KNOWN_DIFFERENCES = {
    "halfcheetah": "gymnasium's HalfCheetah is not our brax model (gymnasium: all 8 body geoms touch the floor, "
                   "MuJoCo's default 100 solver iterations; brax: 5 of them (no torso / shins), 4 iterations)",
    "hopper": "gymnasium's Hopper is not our brax model (gymnasium: RK4 integrator, 100 solver iterations; brax: "
              "Euler, 4 iterations, obs[0] the torso height one substep behind)",
    "walker2d": "gymnasium's Walker2d is not our brax model (gymnasium: RK4 integrator, 100 solver iterations; "
                "brax: Euler, 4 iterations, obs[0] the torso height one substep behind)",
    "ant": "gymnasium's Ant is not our brax model (brax's MJX ant: Newton solver with 1 iteration and 4 line-search "
           "steps; gymnasium: MuJoCo's default 100 iterations)",
    "humanoid": "gymnasium's Humanoid is not our brax model (brax's MJX humanoid: 1 solver iteration, its own "
                "timestep; gymnasium: 100 iterations)",
}
for _name in ("humanoidstandup", "reacher", "inverted_pendulum", "inverted_double_pendulum", "pusher"):
    KNOWN_DIFFERENCES[_name] = (f"our {_name} is brax's re-tuned MuJoCo model, not gymnasium's XML (solver "
                                "settings and contacts may differ)")

# Envs whose MuJoCo state can be set exactly from an observation obs = (qpos[skip:], qvel) (brax's _get_obs of
# these two): env -> skip. Checked by replaying our own data one step (native engine, zero warm start): halfcheetah
# 0 of 200 shipped demo transitions (recorded on MJX) deviate > 1e-3, 0 of 400 native-engine transitions with random
# actions; inverted_pendulum 0 of 400. Left out: hopper / walker2d (brax's obs[0] is the torso height before the last
# substep, and velocities are clipped at 10: the state is not in the observation), ant / humanoid (1 Newton solver
# iteration: a step depends on the solver's warm start, which no observation holds; 40% of our own shipped ant
# transitions deviate), the others (observations are not (qpos, qvel)).
REPLAY = {"halfcheetah": 1, "inverted_pendulum": 0}
REPLAY_SAMPLE = 200
REPLAY_TOL = 1e-3  # relative deviation (L2) of a replayed s_{t+1}
REPLAY_SHARE = 0.01  # warn when more than this share of the sample deviates


class ImportFailure(ValueError):
    """A source that cannot be converted; the message is one line."""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# --- reading, in a child process ------------------------------------------------------------------------------------
def _worker_env() -> dict:
    """The child's environment: ours, without a faulthandler (a reader's crash is reported by its signal)."""
    env = dict(os.environ)
    env.pop("PYTHONFAULTHANDLER", None)
    return env


# The worker runs as a file, not as `-m mairl_jax.data.import_worker`: importing it through the package would
# import mairl_jax.data and with it jax (~2 s per source), which the decoding never needs. Through runpy, not
# `python FILE`: that would put mairl_jax/data/ first on sys.path, where format.py and cli.py shadow other modules.
_WORKER = str(Path(__file__).with_name("import_worker.py"))
_RUN_FILE = "import runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"


def _signal_name(number: int) -> str:
    import signal

    try:
        return f"signal {number}, {signal.Signals(number).name}"
    except ValueError:
        return f"signal {number}"


def read_source(kind: str, source: str, timeout: float = READ_TIMEOUT_S) -> tuple[list[dict], dict]:
    """Decode `source` in a child process -> (episodes [{obs [L+1, do], act [L(, da)], rew [L] | None,
    end (int, int)}], meta {env_id, dataset_id, format}); every failure an ImportFailure naming `source`."""
    with tempfile.TemporaryDirectory(prefix="mairl_import_") as tmp:
        result, error = os.path.join(tmp, "result.npz"), os.path.join(tmp, "error.txt")
        cmd = [sys.executable, "-c", _RUN_FILE, _WORKER, kind, os.path.abspath(source), result, error]
        try:
            proc = subprocess.run(cmd, env=_worker_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ImportFailure(f"cannot read {source}: the reader did not finish in {timeout:.0f} s") from None
        if proc.returncode == 2 and os.path.isfile(error):
            with open(error) as f:  # the user's spelling of the source; never the temporary directory
                reason = f.read().replace(os.path.abspath(source), source).replace(tmp, "<temporary directory>")
            raise ImportFailure(f"cannot read {_one_line(reason)}")
        if proc.returncode < 0:
            raise ImportFailure(f"cannot read {source}: the reader crashed ({_signal_name(-proc.returncode)})")
        if proc.returncode != 0 or not os.path.isfile(result):
            raise ImportFailure(f"cannot read {source}: the reader failed (exit status {proc.returncode})")
        return _load_result(result)


def _load_result(path: str) -> tuple[list[dict], dict]:
    """The child's RESULT.npz (mairl_jax.data.import_worker) -> (episodes, meta)."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        end = z["end"]
        episodes = [{"obs": z[f"{i}/obs"], "act": z[f"{i}/act"],
                     "rew": z[f"{i}/rew"] if f"{i}/rew" in z.files else None, "end": tuple(int(v) for v in end[i])}
                    for i in range(int(z["episodes"]))]
    return episodes, meta


# --- the source's env -----------------------------------------------------------------------------------------------
def our_env_for(env_id: str) -> str | None:
    """Our env for a gymnasium id ('HalfCheetah-v4', 'mujoco/Ant-v5', ...) via GYM_IDS, else None."""
    base = re.sub(r"-v\d+$", "", env_id.rsplit("/", 1)[-1])
    return GYM_IDS.get(re.sub(r"[-_]", "", base).lower())


def check_source_env(source: str, env_id: str | None, env: str, force: bool) -> None:
    """Refuse a source whose metadata names another env than --env (unless force); no env id: nothing to check."""
    if env_id is None or force or env_id == env:
        return
    ours = our_env_for(env_id)
    if ours == env:
        return
    what = f"our '{ours}'" if ours else "none of our envs"
    raise ImportFailure(f"{source}: its metadata names env '{env_id}' ({what}), not --env '{env}'; "
                        "pass --force-env to import it anyway")


# --- conversion -----------------------------------------------------------------------------------------------------
def _imitation_terminated(source: str, i: int, end: tuple[int, int], mode: str) -> bool:
    """Our `terminated` for trajectory i from (imitation's `terminal`, the last info's TimeLimit.truncated | -1)."""
    terminal, info_truncated = end
    if not terminal:
        return False  # a fragment without the episode's end: a truncation for us
    if mode != "auto":
        return mode == "termination"
    if info_truncated < 0:
        raise ImportFailure(f"{source}: trajectory {i}: imitation's 'terminal' does not tell a time limit from a "
                            "termination and its infos do not say; pass --terminal termination or --terminal truncation")
    return not info_truncated


def episodes_for(kind: str, source: str, decoded: Sequence[dict], terminal: str = "auto") -> list[tuple]:
    """Decoded episodes -> [(obs, act, rew | None, terminated)]. Minari: termination wins over truncation."""
    if kind == "minari":
        return [(e["obs"], e["act"], e["rew"], bool(e["end"][0])) for e in decoded]
    return [(e["obs"], e["act"], e["rew"], _imitation_terminated(source, i, e["end"], terminal))
            for i, e in enumerate(decoded)]


def _as_2d(act: np.ndarray) -> np.ndarray:
    return act[:, None] if act.ndim == 1 else act


def to_demonstrations(env: str, episodes: Sequence[tuple], expected: dict | None = None,
                      source: str = "<import>") -> Demonstrations:
    """Episodes [(obs [L+1, do], act [L, da], rew [L] | None, terminated)] -> validated Demonstrations (our rules;
    with `expected` = {obs_dim, act_dim, env, discrete} also the env's sizes). Raises DemoError naming `source`."""
    if not episodes:
        raise demo_error(source, "ep_len", "at least one episode", "0 episodes")
    missing = sum(r is None for _, _, r, _ in episodes)
    eps, dims = [], None
    with np.errstate(over="ignore", invalid="ignore"):  # float64 overflow -> inf, reported by validate
        for i, (o, a, r, t) in enumerate(episodes):
            a = _as_2d(np.asarray(a))
            ep = (np.asarray(o, np.float32), a.astype(np.float32),
                  np.zeros(len(a), np.float32) if r is None else np.asarray(r, np.float32), bool(t))
            eps.append(check_episode(source, i, ep, dims))  # names the user's file, not '<from_episodes>'
            dims = (eps[0][0].shape[1], eps[0][1].shape[1])
    raw = {"format_version": np.array(FORMAT_VERSION), "env": np.array(env, dtype=np.str_),
           "ep_len": np.array([len(e[1]) for e in eps], dtype=np.int64), "obs": np.concatenate([e[0] for e in eps]),
           "act": np.concatenate([e[1] for e in eps]), "rew": np.concatenate([e[2] for e in eps]),
           "terminated": np.array([e[3] for e in eps], dtype=bool)}  # data.from_episodes, errors naming `source`
    demos = validate(source, raw, **(expected or {}))
    if missing:
        print(f"note: {missing} episode(s) without rewards: rew written as 0", file=sys.stderr)
    return demos


def _check_magnitude(source: str, field: str, arr: np.ndarray, rows_per_episode: np.ndarray) -> None:
    """Raise naming the first row with |value| > MAX_ABS (finite values: NaN / inf are validate's)."""
    big = np.abs(arr.reshape(arr.shape[0], -1)).max(axis=1) > MAX_ABS
    if not big.any():
        return
    row = int(np.flatnonzero(big)[0])
    episode = int(np.searchsorted(np.cumsum(rows_per_episode), row, side="right"))
    within = row - int(episode_starts(rows_per_episode)[episode])
    value = float(np.abs(arr[row]).max())
    raise demo_error(source, field, f"|values| <= {MAX_ABS:.0e}", f"{value:.3g} at row {within} of the episode "
                     "(damaged bytes or not a simulator's state)", episode)


def check_plausible(source: str, demos: Demonstrations, episode_length: int | None) -> None:
    """Silent-corruption checks beyond our format: magnitudes and episode lengths within the env's time limit."""
    _check_magnitude(source, "obs", demos.obs, demos.ep_len + 1)
    _check_magnitude(source, "act", demos.act, demos.ep_len)
    _check_magnitude(source, "rew", demos.rew, demos.ep_len)
    if episode_length is not None:
        long = np.flatnonzero(demos.ep_len > episode_length)
        if long.size:
            i = int(long[0])
            raise demo_error(source, "ep_len", f"<= {episode_length} steps (the env's time limit)",
                             f"{int(demos.ep_len[i])} (a damaged file, or a longer time limit than ours)", i)


# --- physics --------------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _quiet():
    """Silence Python warnings and the C libraries' writes to fd 2 (MuJoCo / brax chatter while models load)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError):  # no fd 2 to silence
            yield
            return
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def _base_env(env: str) -> tuple[str, tuple]:
    """(brax env name, mass_scale) of a registered MuJoCo env or variant."""
    try:
        from envs.brax_envs import VARIANTS
    except ImportError:
        return env, ()
    return VARIANTS.get(env, (env, ()))


def _native_model(env: str, built=None):
    """(MjModel with our solver options, n_frames) of our env (envs.native_mujoco), quietly; built: the registered
    env already made (a BraxEnv: its brax env is reused instead of building another)."""
    from envs.native_mujoco import brax_env, native_model

    with _quiet():
        benv = getattr(built, "brax_env", None)
        if benv is None or not hasattr(benv, "sys"):
            base, scale = _base_env(env)
            benv = brax_env(base, mass_scale=scale)
        return native_model(benv), int(benv._n_frames)


def _transitions(demos: Demonstrations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s [M, do], a [M, da], s' [M, do]) float64, M = demos.num_steps (data.to_transitions without jax)."""
    first_obs = episode_starts(demos.ep_len + 1)
    rows = np.concatenate([f + np.arange(n) for f, n in zip(first_obs, demos.ep_len)]).astype(np.int64)
    obs = demos.obs.astype(np.float64)
    return obs[rows], demos.act.astype(np.float64), obs[rows + 1]


def replay_deviation(env: str, demos: Demonstrations, n: int = REPLAY_SAMPLE, seed: int = 0,
                     model=None) -> np.ndarray:
    """[k <= n] relative L2 deviation ||f(s, a) - s'|| / max(||s'||, 1e-6) of k sampled transitions replayed one
    step in our MuJoCo model f (state set from s: REPLAY's layout, zero warm start). model: (MjModel, n_frames) to
    use instead of our env's (tests)."""
    import mujoco

    skip = REPLAY[_base_env(env)[0]]
    m, n_frames = model or _native_model(env)
    obs, act, nxt = _transitions(demos)
    nq, nv = m.nq, m.nv
    idx = np.random.default_rng(seed).choice(len(obs), min(n, len(obs)), replace=False)
    d = mujoco.MjData(m)
    out = np.empty(len(idx))
    for k, i in enumerate(idx):
        mujoco.mj_resetData(m, d)
        d.qpos[skip:], d.qvel[:], d.ctrl[:] = obs[i, :nq - skip], obs[i, nq - skip:nq - skip + nv], act[i]
        for _ in range(n_frames):
            mujoco.mj_step(m, d)
        pred, target = np.concatenate([d.qpos[skip:], d.qvel]), nxt[i, :nq - skip + nv]
        out[k] = np.linalg.norm(pred - target) / max(np.linalg.norm(target), 1e-6)
    return out


def physics_check(source: str, env: str, demos: Demonstrations, env_id: str | None, model=None,
                  built=None) -> str | None:
    """One line for stderr about the source's physics vs ours (None: nothing to say, e.g. not a MuJoCo env).

    Replayable envs (REPLAY): a `warning:` when more than REPLAY_SHARE of the sampled transitions deviate >
    REPLAY_TOL, else a `note:` that they match. Others: a `warning:` from KNOWN_DIFFERENCES, saying no replay ran.
    model: (MjModel, n_frames) to replay in (tests); built: the registered env, whose model is reused."""
    base = _base_env(env)[0]
    known = KNOWN_DIFFERENCES.get(base)
    origin = f"source env {env_id}" if env_id else "source env not named in the file"
    if base in REPLAY:
        try:
            dev = replay_deviation(env, demos, model=model or _native_model(env, built))
        except Exception as exc:  # no mujoco / brax here: fall back on the table
            return (f"warning: {source}: could not replay transitions in our {env} ({_one_line(type(exc).__name__)}); "
                    + (known or "physics not checked"))
        if len(dev) == 0:
            return f"warning: {source}: no transition could be replayed in our {env}; physics not checked"
        bad = int((dev > REPLAY_TOL).sum())
        if bad > REPLAY_SHARE * len(dev):
            return (f"warning: {source}: physics differ from our {env}: {bad} of {len(dev)} sampled transitions "
                    f"({100 * bad / len(dev):.1f}%) replayed one step in our model deviate > {REPLAY_TOL:g} relative "
                    f"(median {np.median(dev):.1e}; {origin})" + (f"; {known}" if known else ""))
        return (f"note: {source}: {len(dev) - bad} of {len(dev)} sampled transitions replayed one step in our {env} "
                f"model match within {REPLAY_TOL:g} relative")
    if known is None:
        return None
    return (f"warning: {source}: physics not checked (our {env}'s state cannot be set from its observations, so no "
            f"replay); {origin}; {known}")


# --- the command ----------------------------------------------------------------------------------------------------
def _make_env(env: str):
    """The registered env, built quietly (its `spec`; a brax env's model for the replay); one line if it cannot be."""
    try:
        from envs import registry

        with _quiet():
            return registry.make(env)
    except Exception as exc:  # unknown env, missing optional dependency
        raise ImportFailure(_one_line(f"--env '{env}': {exc}")) from None


def _expected(spec, env: str) -> dict:
    """load()'s expectations (obs/act sizes, env, discrete) for registered env `env` with EnvSpec `spec`."""
    return {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "env": env, "discrete": spec.discrete}


def _write(out: str, demos: Demonstrations, env: str) -> dict:
    """data.save (atomic) + re-load; an OSError names OUT, never the temp file beside it."""
    try:
        data.save(out, demos)
    except OSError as exc:
        raise ImportFailure(f"cannot write {out}: {exc.strerror or type(exc).__name__}") from None
    return data.summary(data.load(out, env=env))


def convert(kind: str, source: str, out: str, env: str, terminal: str = "auto", force_env: bool = False,
            overwrite: bool = False) -> dict:
    """Read `source` (kind imitation | minari), check it for `env`, write `out`; returns data.summary of the file."""
    if not os.path.exists(source):
        raise ImportFailure(f"{source}: no such file or directory")
    if os.path.exists(out) and not overwrite:
        raise ImportFailure(f"{out} exists; pass --overwrite to replace it")
    if os.path.isdir(out):
        raise ImportFailure(f"{out} is a directory")
    decoded, meta = read_source(kind, source)
    check_source_env(source, meta.get("env_id"), env, force_env)
    built = _make_env(env)
    spec = built.spec
    demos = to_demonstrations(env, episodes_for(kind, source, decoded, terminal), _expected(spec, env), source)
    check_plausible(source, demos, getattr(spec, "episode_length", None))
    line = physics_check(source, env, demos, meta.get("env_id"), built=built)
    if line:
        print(line, file=sys.stderr)
    return _write(out, demos, env)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m mairl_jax.data import ...`: 0 written, 2 refused (one `error:` line on stderr, nothing written)."""
    p = argparse.ArgumentParser(prog="python -m mairl_jax.data import", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=("imitation", "minari"))
    p.add_argument("source", help="imitation: datasets directory or npz; minari: dataset directory or main_data.hdf5")
    p.add_argument("out", help="our .npz to write")
    p.add_argument("--env", required=True, help="registered env the demonstrations belong to (sizes checked)")
    p.add_argument("--terminal", choices=TERMINAL_CHOICES, default="auto",
                   help="imitation: what its `terminal` flag means (auto: the infos' TimeLimit.truncated)")
    p.add_argument("--force-env", action="store_true",
                   help="import although the source's metadata names another env than --env")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    args = p.parse_args(argv)
    try:
        summary = convert(args.kind, args.source, args.out, args.env, args.terminal, args.force_env, args.overwrite)
    except (ImportFailure, DemoError, OSError) as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug of ours: still one line, never a traceback
        print(f"error: importing {args.source} failed unexpectedly ({type(exc).__name__}: {_one_line(exc)}); "
              "please report it", file=sys.stderr)
        return 2
    print(json.dumps(summary, allow_nan=False))
    return 0
