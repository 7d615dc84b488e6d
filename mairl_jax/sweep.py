"""Seed sweeps: `python -m mairl_jax.sweep --env ENV --algo mairl --seeds 8 [--grid key=v1,v2 ...] --run-dir DIR`.

Every other flag is a flag of `python -m mairl_jax.cli` (`--preset tiny`, `--train.iterations 20`, ...).

Seeds are one vmapped axis of ONE jitted training program per grid point:

* seed k uses exactly the keys of a single run: `key_init, key_eval = split(PRNGKey(k))` (runner.run). The
  initial state is bitwise that of `python -m mairl_jax.cli --seed k`; after training it is NOT bitwise equal
  (so neither is summary.json's state_digest): XLA compiles the batched program differently (measured on CPU:
  optax Adam's update is 1 ulp off under vmap, sharded or not), and Adam amplifies such noise in parameters
  whose true gradient is zero (softmax-invariant biases). What tests/test_sweep.py checks instead: the
  collected data (replay buffer, env states, PRNG keys, counters) stays bitwise equal, and the learned policy,
  reward and model agree within float tolerance. Two sweeps on the same devices are bitwise equal, padded or not.
* the state is `vmap(algo.init)` and the chunk `jit(vmap(algo.make_chunk()))`, with the seed axis (the
  leading axis of every state leaf) sharded over the devices of a 1-D Mesh named 'seed'
  (`NamedSharding(mesh, P('seed'))`); the expert data is replicated. No pmap.
* a seed count that is not a multiple of the device count is PADDED: seeds S..S_pad-1 are computed with the
  others (they are ordinary seeds, so the real seeds are unaffected) and dropped; the log says which.
* `--devices N` uses only the first N devices (single process); default all of them.
* `--compile-cache DIR|off`: the persistent compilation cache (default DIR/.jax_cache, unless
  JAX_COMPILATION_CACHE_DIR is set): finalize's per-seed evaluation programs and reruns load from it.

Grid: `--grid key=v1,v2` (repeatable; the grid is the Cartesian product) takes dotted Config keys
(`train.entropy_weight=0.1,1.0`, `disc.lr=1e-3,3e-4`); values are parsed by the CLI exactly like
`--key value`. Every grid point runs as its own program, one after another (hyperparameters are not vmapped:
a value that changes shapes needs a program of its own anyway, and one path for all keys keeps a grid point
identical to a plain sweep with that flag).

Files, per grid point `DIR/<point>/` (`<point>` is `base` without --grid, else `key=value__key=value`):

    config.json          the sweep's config (seed-independent part + seeds); a changed rerun fails with a diff
    checkpoints/         the vmapped state every train.checkpoint_every chunks (CheckpointStore); a rerun resumes
    demos.npz            GridWorld: the generated demonstrations (one copy for all seeds)
    seed_<k>/            a single run's files: config.json (with seed k), metrics.jsonl, summary.json
                         (state_digest included), learning_curve.png (+ reward_heatmaps.png on GridWorld),
                         written by runner.finalize on seed k's slice of the state
    sweep.json           mean, std (population, ddof=0), min, max and per-seed values of every numeric summary
                         metric (over the finite values; a non-finite value is listed as null), digests, timing
    learning_curves.png  return_mean over iterations: mean and min-max band over seeds (plots.seed_band)

A seed whose policy updates stay non-finite for train.max_nonfinite iterations does not stop the sweep (a
single run would halt): it is reported once on the console and listed under `halted` in sweep.json.

Multi-host: jax.distributed.initialize() is called only when a cluster is detected from the environment
(SLURM with SLURM_NTASKS > 1, Open MPI's mpirun, or JAX_COORDINATOR_ADDRESS with JAX_NUM_PROCESSES and
JAX_PROCESS_ID). The mesh spans all processes' devices; each process writes only the seed directories of its
addressable shards; process 0 writes the grid point's files, reading the other seeds' summary.json through
the (assumed shared) file system. Checkpoints are single-process only (CheckpointStore needs fully addressable
arrays): with several processes they are skipped with a warning.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import shutil
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

SWEEP_FORMAT = 1


class SweepError(RuntimeError):
    """A sweep cannot start or had to stop; the message is one line for the user."""


# --------------------------------------------------------------------------------------------------------------
# Multi-host start-up (before anything touches a JAX backend)
# --------------------------------------------------------------------------------------------------------------

def cluster_detected(environ=os.environ) -> str | None:
    """The cluster kind if this process is one of several launched together, else None."""
    if all(k in environ for k in ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID",
                                  "SLURM_LOCALID")) and int(environ["SLURM_NTASKS"]) > 1:
        return "slurm"
    if "OMPI_MCA_orte_hnp_uri" in environ and int(environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        return "ompi"
    if environ.get("JAX_COORDINATOR_ADDRESS") and int(environ.get("JAX_NUM_PROCESSES", "1")) > 1:
        return "env"
    return None


def maybe_initialize_distributed(environ=os.environ) -> bool:
    """jax.distributed.initialize() when a cluster is detected (see the module docstring). Returns whether it ran."""
    kind = cluster_detected(environ)
    if kind is None:
        return False
    import jax

    if kind == "env":  # jax reads the coordinator from the environment itself, but not the process count/id
        if "JAX_PROCESS_ID" not in environ:
            raise SweepError("JAX_COORDINATOR_ADDRESS and JAX_NUM_PROCESSES are set but JAX_PROCESS_ID is not")
        jax.distributed.initialize(num_processes=int(environ["JAX_NUM_PROCESSES"]),
                                   process_id=int(environ["JAX_PROCESS_ID"]))
    else:  # SLURM and Open MPI are auto-detected by jax
        jax.distributed.initialize()
    return True


# --------------------------------------------------------------------------------------------------------------
# Arguments and the grid
# --------------------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class SweepArgs:
    seeds: int
    grid: tuple[str, ...]
    run_dir: str | None
    devices: int | None
    compile_cache: str | None  # None: <run dir>/.jax_cache unless JAX already has one; "off": none
    cli_argv: tuple[str, ...]  # everything else, for cli.parse


@dataclasses.dataclass(frozen=True)
class GridPoint:
    """One point of the grid: (dotted key, value as typed) pairs; `name` is its directory."""

    overrides: tuple[tuple[str, str], ...] = ()

    @property
    def name(self) -> str:
        return "__".join(f"{k}={v}" for k, v in self.overrides) or "base"

    def argv(self) -> list[str]:
        return [a for k, v in self.overrides for a in (f"--{k}", v)]


def parse_args(argv: Sequence[str]) -> SweepArgs:
    """Splits the sweep's own flags from the CLI's."""
    p = argparse.ArgumentParser(prog="python -m mairl_jax.sweep", add_help=False)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--grid", action="append", default=[])
    p.add_argument("--run-dir", "--run_dir", dest="run_dir", default=None)
    p.add_argument("--devices", type=int, default=None)
    p.add_argument("--compile-cache", "--compile_cache", dest="compile_cache", default=None)
    p.add_argument("--seed", dest="single_seed", default=None)
    known, rest = p.parse_known_args(list(argv))
    if "-h" in rest or "--help" in rest:
        print(__doc__ + "\nConfig flags: python -m mairl_jax.cli --help")
        raise SystemExit(0)
    if known.single_seed is not None:
        raise SweepError("--seed is a single-run flag; a sweep takes --seeds N (seeds 0..N-1)")
    if known.seeds is None or known.seeds < 1:
        raise SweepError("--seeds N (N >= 1) is required")
    if known.devices is not None and known.devices < 1:
        raise SweepError(f"--devices must be >= 1, got {known.devices}")
    return SweepArgs(known.seeds, tuple(known.grid), known.run_dir, known.devices, known.compile_cache, tuple(rest))


def _check_key(key: str) -> None:
    """Raises SweepError unless `key` is a dotted path to a (leaf) field of Config."""
    from mairl_jax.config import Config

    if key in ("seed", "run_dir", "env", "algo", "preset", "force_new"):
        raise SweepError(f"--grid: '{key}' cannot be swept (seeds come from --seeds; run one sweep per {key})")
    node = Config()
    for part in key.split("."):
        if not dataclasses.is_dataclass(node) or part not in {f.name for f in dataclasses.fields(node)}:
            raise SweepError(f"--grid: unknown config key '{key}'")
        node = getattr(node, part)
    if dataclasses.is_dataclass(node):
        raise SweepError(f"--grid: '{key}' is a section; name one of its fields ('{key}.<field>')")


def grid_points(specs: Sequence[str]) -> list[GridPoint]:
    """The Cartesian product of `key=v1,v2` specs, in the order given."""
    axes, seen = [], set()
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip().lstrip("-")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key or not vals:
            raise SweepError(f"--grid expects key=v1,v2 (e.g. train.entropy_weight=0.1,1.0), got '{spec}'")
        if key in seen:
            raise SweepError(f"--grid: key '{key}' given twice")
        _check_key(key)
        seen.add(key)
        axes.append([(key, v) for v in dict.fromkeys(vals)])
    return [GridPoint(tuple(combo)) for combo in itertools.product(*axes)]


# --------------------------------------------------------------------------------------------------------------
# The vmapped, sharded program
# --------------------------------------------------------------------------------------------------------------

def padded_count(seeds: int, devices: int) -> int:
    """Smallest multiple of `devices` that is >= `seeds`."""
    return -(-seeds // devices) * devices


def seed_keys(seeds: Sequence[int]):
    """(key_init [S, 2], key_eval [S, 2]) as numpy, derived exactly as runner.run derives them."""
    import jax

    pairs = [jax.random.split(jax.random.PRNGKey(int(s))) for s in seeds]
    return np.stack([np.asarray(p[0]) for p in pairs]), np.stack([np.asarray(p[1]) for p in pairs])


def local_rows(x) -> dict[int, np.ndarray]:
    """{global seed index: host copy of that row} for the rows of a seed-sharded array held by this process."""
    out = {}
    for shard in x.addressable_shards:
        start = (shard.index[0].start or 0) if shard.index else 0
        data = np.asarray(shard.data)
        for j in range(data.shape[0]):
            out.setdefault(start + j, data[j])
    return out


class SeedSweep:
    """One grid point's training program: the state of `num_seeds` (padded) seeds sharded over a 'seed' mesh.

    algo: a trainer.Mairl (its cfg.seed and cfg.run_dir are not used); expert: Transitions [M].
    """

    def __init__(self, algo, expert, num_seeds: int, devices=None):
        import jax
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

        self.algo = algo
        devices = list(jax.devices() if devices is None else devices)
        self.mesh = Mesh(np.asarray(devices), ("seed",))
        self.num_devices = len(devices)
        self.num_seeds = num_seeds
        self.num_computed = padded_count(num_seeds, len(devices))
        self.seed_sharding = NamedSharding(self.mesh, P("seed"))
        self.replicated = NamedSharding(self.mesh, P())
        self.expert = jax.tree.map(lambda x: self._global(np.asarray(x), self.replicated), expert)
        k_init, k_eval = seed_keys(range(self.num_computed))
        self.key_init = self._global(k_init, self.seed_sharding)
        self.key_eval = self._global(k_eval, self.seed_sharding)
        sh = self.seed_sharding
        self.init = jax.jit(jax.vmap(algo.init, in_axes=(0, None)), out_shardings=sh)
        self.chunk = jax.jit(jax.vmap(algo.make_chunk(), in_axes=(0, None)), out_shardings=(sh, sh),
                             donate_argnums=0)
        self.evaluate = jax.jit(jax.vmap(self._eval_one, in_axes=(0, 0, None)), out_shardings=sh)

    @staticmethod
    def _global(x: np.ndarray, sharding):
        """A global array from a host array every process holds in full (works with several processes)."""
        import jax

        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    def _eval_one(self, state, key_eval, iteration):
        """runner's per-chunk evaluation of one seed: returns [eval_episodes]."""
        import jax
        from mairl_jax import evaluate

        algo = self.algo
        act = evaluate.policy_act_fn(algo.policy, state.policy_params, state.norm, False)
        return evaluate.episode_returns(algo.env, act, jax.random.fold_in(key_eval, iteration),
                                        algo.cfg.train.eval_episodes)

    def init_state(self):
        """The vmapped initial state [S_pad, ...], sharded over the seed axis."""
        return self.init(self.key_init, self.expert)

    def step(self, state):
        """One chunk of every seed: (state, metrics {name: [S_pad, iters_per_chunk]})."""
        return self.chunk(state, self.expert)

    def eval_returns(self, state, iteration: int):
        """[S_pad, eval_episodes] episode returns of every seed (runner's key: fold_in(key_eval, iteration))."""
        return self.evaluate(state, self.key_eval, iteration)

    def local_seeds(self) -> list[int]:
        """The real seeds whose rows this process holds, ascending."""
        return sorted(k for k in local_rows(self.key_init) if k < self.num_seeds)

    def seed_state(self, state, seed: int):
        """Seed `seed`'s slice of the state, copied onto this process's first device (it must hold that row)."""
        import jax

        device = jax.local_devices()[0]

        def row(x):
            for shard in x.addressable_shards:
                start = (shard.index[0].start or 0) if shard.index else 0
                if start <= seed < start + shard.data.shape[0]:
                    return jax.device_put(shard.data[seed - start], device)
            raise KeyError(f"seed {seed} is not held by process {jax.process_index()}")

        return jax.tree.map(row, state)

    def seed_states(self, state) -> Iterator[tuple[int, Any]]:
        """(seed, that seed's state) for this process's real seeds, one at a time (one seed on the host at once)."""
        for k in self.local_seeds():
            yield k, self.seed_state(state, k)


# --------------------------------------------------------------------------------------------------------------
# Aggregates
# --------------------------------------------------------------------------------------------------------------

def _numeric(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def aggregate(summaries: dict[int, dict]) -> dict[str, dict]:
    """{metric: {mean, std, min, max, n, values}} for every numeric summary field (the seed itself excluded).

    Statistics are over the finite values (std with ddof=0); `values` lists every seed in seed order, a
    non-finite value as None.
    """
    seeds = sorted(summaries)
    names = [k for k in dict.fromkeys(k for s in seeds for k in summaries[s])
             if k != "seed" and any(_numeric(summaries[s].get(k)) for s in seeds)]
    out = {}
    for name in names:
        vals = [summaries[s].get(name) for s in seeds]
        vals = [float(v) if _numeric(v) else None for v in vals]
        finite = np.asarray([v for v in vals if v is not None and math.isfinite(v)], np.float64)
        stats = ({"mean": float(finite.mean()), "std": float(finite.std()), "min": float(finite.min()),
                  "max": float(finite.max())} if finite.size else
                 {"mean": None, "std": None, "min": None, "max": None})
        out[name] = {**stats, "n": int(finite.size),
                     "values": [v if v is not None and math.isfinite(v) else None for v in vals]}
    return out


# --------------------------------------------------------------------------------------------------------------
# The host loop of one grid point
# --------------------------------------------------------------------------------------------------------------

class _Stop:
    """Set by SIGTERM/SIGINT; the loop checkpoints and exits at the next chunk boundary."""

    requested = False

    def __call__(self, signum, frame):
        self.requested = True


def _log(msg: str) -> None:
    import jax

    if jax.process_index() == 0:
        print(msg, flush=True)


def sweep_root(args: SweepArgs) -> Path:
    """DIR: --run-dir, default runs/sweep-<env>-<algo>."""
    if args.run_dir:
        return Path(args.run_dir)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default="gridworld")
    pre.add_argument("--algo", default="mairl")
    known, _ = pre.parse_known_args(list(args.cli_argv))
    return Path(f"runs/sweep-{known.env}-{known.algo}")


def point_config(args: SweepArgs, point: GridPoint):
    """The Config of a grid point (seed 0, run_dir = the grid point's directory)."""
    from mairl_jax.cli import parse

    cfg = parse(list(args.cli_argv) + point.argv())
    return dataclasses.replace(cfg, seed=0, run_dir=str(sweep_root(args) / point.name))


def enable_compile_cache(args: SweepArgs) -> str | None:
    """The persistent compilation cache (process-wide; called by main only). Returns its directory.

    runner.finalize compiles its evaluation programs once per seed; with the cache every seed after the first
    loads them (measured on GridWorld tiny, CPU: ~12 s -> ~1.5 s per seed), and a rerun or resume skips the
    training program's compile too. An existing JAX setting (JAX_COMPILATION_CACHE_DIR) is left as it is.
    """
    import jax

    if args.compile_cache == "off":
        return None
    if args.compile_cache is None and jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = args.compile_cache or str(sweep_root(args) / ".jax_cache")
    jax.config.update("jax_compilation_cache_dir", path)
    return path


def _prepare_point_dir(cfg, args: SweepArgs, point: GridPoint, num_computed: int, multi: bool) -> Path:
    from mairl_jax import checkpoint as ckpt
    from mairl_jax.config import to_dict

    point_dir = Path(cfg.run_dir)
    point_dir.mkdir(parents=True, exist_ok=True)
    if cfg.force_new and not multi:
        shutil.rmtree(point_dir / "checkpoints", ignore_errors=True)
        for name in ("config.json", "sweep.json", "learning_curves.png"):
            (point_dir / name).unlink(missing_ok=True)
    as_dict = to_dict(dataclasses.replace(cfg, force_new=False))
    as_dict.pop("seed")
    record = {"sweep": {"seeds": args.seeds, "computed_seeds": num_computed,
                        "grid_point": dict(point.overrides)}, "config": as_dict}
    ckpt.check_config(point_dir, record)
    import jax

    if jax.process_index() == 0:
        ckpt.write_config(point_dir, record)
    return point_dir


def run_point(args: SweepArgs, point: GridPoint) -> dict | None:
    """Trains (or resumes) every seed of one grid point; returns sweep.json's content (None off process 0)."""
    import jax

    from mairl_jax import checkpoint as ckpt
    from mairl_jax import data, plots
    from mairl_jax.logging import JsonlSink, Progress, read_jsonl
    from mairl_jax import runner
    from mairl_jax.runner import expert_demos, finalize, make_env, prepare_run_dir
    from mairl_jax.trainer import Mairl

    cfg = point_config(args, point)
    t = cfg.train
    if cfg.algo != "mairl":
        raise SweepError(f"the sweep runs --algo mairl only (got {cfg.algo}); run baselines with mairl_jax.cli")
    if t.iterations % t.iters_per_chunk:
        raise SweepError(f"train.iterations ({t.iterations}) must be a multiple of train.iters_per_chunk "
                         f"({t.iters_per_chunk})")
    multi = jax.process_count() > 1
    if args.devices is not None and multi:
        raise SweepError("--devices is for a single process; with several processes the mesh spans all devices")
    devices = jax.devices()
    if args.devices is not None:
        if args.devices > len(devices):
            raise SweepError(f"--devices {args.devices}: only {len(devices)} devices")
        devices = devices[:args.devices]
    num_computed = padded_count(args.seeds, len(devices))
    point_dir = _prepare_point_dir(cfg, args, point, num_computed, multi)
    _log(f"== {point.name}: {args.seeds} seeds on {len(devices)} {devices[0].platform} device(s)"
         f" in {jax.process_count()} process(es) -> {point_dir}")
    if num_computed > args.seeds:
        _log(f"padding {args.seeds} seeds to {num_computed} (a multiple of {len(devices)} devices): seeds "
             f"{args.seeds}..{num_computed - 1} are computed and dropped")

    env = make_env(cfg)
    demos = expert_demos(cfg, env)
    if cfg.env == "gridworld" and jax.process_index() == 0:
        data.save(point_dir / "demos.npz", demos)
    algo = Mairl(cfg, env)
    program = SeedSweep(algo, data.to_transitions(demos), args.seeds, devices)
    local = program.local_seeds()
    seed_cfgs = {k: dataclasses.replace(cfg, seed=k, run_dir=str(point_dir / f"seed_{k}")) for k in local}
    for c in seed_cfgs.values():
        prepare_run_dir(c)

    # The per-chunk GridWorld reward recovery of runner's rows (absent in older runners).
    reward_metrics = getattr(runner, "gridworld_reward_metrics", None) if cfg.env == "gridworld" else None
    state = program.init_state()
    store, restored = None, None
    if multi:
        warnings.warn("several processes: the sweep writes no checkpoints (single-process only)", stacklevel=2)
    else:
        store = ckpt.CheckpointStore(point_dir / "checkpoints", max_to_keep=t.keep_checkpoints)
        restored = store.restore_latest(state)
        if restored is not None:
            state = restored[1]
            _log(f"resumed from iteration {_iteration(state)} ({point_dir / 'checkpoints'})")
    start_it = _iteration(state)
    sinks = {k: JsonlSink(Path(c.run_dir) / "metrics.jsonl", start_it if restored else None)
             for k, c in seed_cfgs.items()}
    wall0 = {k: (s.rows[-1]["wall_s"] if s.rows else 0.0) for k, s in sinks.items()}
    halted: dict[int, int] = {}
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    progress, start, n_chunks = Progress(t.iterations, start_it), time.time(), 0
    try:
        while _iteration(state) < t.iterations:
            state, m = program.step(state)
            n_chunks += 1
            it = _iteration(state)
            returns = local_rows(program.eval_returns(state, it))
            m_rows = {name: local_rows(v) for name, v in m.items()}
            views = _reward_views(state, local) if reward_metrics is not None else {}
            steps, streak = local_rows(state.env_steps), local_rows(state.nonfinite_streak)
            now = time.time() - start
            for k in local:
                row = {"iteration": it, "env_steps": int(steps[k]), "wall_s": wall0[k] + now,
                       "return_mean": float(returns[k].mean()),
                       **{name: float(v[k][-1]) for name, v in m_rows.items()},
                       **(reward_metrics(seed_cfgs[k], algo, views[k])[0] if views else {})}
                sinks[k].write(row)
                if int(streak[k]) >= t.max_nonfinite and k not in halted:
                    halted[k] = it
                    print(f"warning: seed {k}: {int(streak[k])} non-finite policy updates in a row at iteration "
                          f"{it}; it keeps training with the others and is listed under 'halted'", flush=True)
            means = _seed_stats({k: float(r.mean()) for k, r in returns.items()}, args.seeds, multi)
            progress_metrics = {"return_mean": means[0], "return_min": means[1], "return_max": means[2]}
            for name in ("disc_loss", "dyn_loss", "model_err"):
                if name in m_rows:
                    progress_metrics[name] = float(np.mean([m_rows[name][k][-1] for k in local]))
            if jax.process_index() == 0:
                progress.update(it, progress_metrics)
            out_of_time = runner.budget_spent(t, time.time() - start, it)
            if store is not None and (stop.requested or out_of_time or n_chunks % t.checkpoint_every == 0
                                      or it >= t.iterations):
                store.save(it, state, metrics={"return_mean": means[0]}, score=means[0])
            if stop.requested:
                raise KeyboardInterrupt
            if out_of_time:
                break
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if store is not None:
            store.close()
    train_wall = time.time() - start

    key_eval = dict(zip(range(program.num_computed), seed_keys(range(program.num_computed))[1]))
    for k, seed_state in program.seed_states(state):
        finalize(seed_cfgs[k], Mairl(seed_cfgs[k], env), seed_state, sinks[k], jax.numpy.asarray(key_eval[k]))
    if multi:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(f"mairl_sweep_finalized_{point.name}")
    if jax.process_index() != 0:
        return None
    summaries, curves, missing = {}, {}, []
    for k in range(args.seeds):
        path = point_dir / f"seed_{k}" / "summary.json"
        if not path.exists():
            missing.append(k)
            continue
        summaries[k] = json.loads(path.read_text())
        rows = read_jsonl(path.parent / "metrics.jsonl")
        curves[k] = {int(r["iteration"]): r.get("return_mean", math.nan) for r in rows}
    xs = sorted(set().union(*curves.values())) if curves else []
    band = np.asarray([[curves[k].get(x, math.nan) for x in xs] for k in sorted(curves)], np.float64)
    plots.seed_band({f"{cfg.algo} {point.name}": band}, xs, point_dir / "learning_curves.png", ylabel="return_mean")
    result = {
        "format": SWEEP_FORMAT, "env": cfg.env, "algo": cfg.algo, "grid_point": point.name,
        "overrides": dict(point.overrides), "seeds": list(range(args.seeds)), "computed_seeds": program.num_computed,
        "padded_seeds": list(range(args.seeds, program.num_computed)), "devices": program.num_devices,
        "processes": jax.process_count(), "iterations": _iteration(state), "train_wall_s": train_wall,
        "resumed_from": start_it if restored else None, "halted": {str(k): v for k, v in sorted(halted.items())},
        "missing_seeds": missing, "metrics": aggregate(summaries),
        "state_digests": {str(k): s.get("state_digest") for k, s in sorted(summaries.items())},
    }
    (point_dir / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _reward_views(state, seeds) -> dict[int, Any]:
    """{seed: an object with that seed's disc_ema and norm} (all runner.gridworld_reward_metrics reads)."""
    import types

    import jax

    leaves, treedef = jax.tree_util.tree_flatten({"disc_ema": state.disc_ema, "norm": state.norm})
    rows = [local_rows(leaf) for leaf in leaves]
    return {k: types.SimpleNamespace(**jax.tree_util.tree_unflatten(treedef, [r[k] for r in rows])) for k in seeds}


def _iteration(state) -> int:
    """The iteration count of the seeds (the same for every seed) held by this process."""
    return int(min(local_rows(state.iteration).values()))


def _seed_stats(values: dict[int, float], num_seeds: int, multi: bool) -> tuple[float, float, float]:
    """(mean, min, max) over the real seeds of all processes; `values` holds every row this process computes."""
    arr = np.asarray(sorted(values.items()), np.float64).reshape(-1, 2)  # (seed, value); same length on every process
    if multi:
        from jax.experimental import multihost_utils

        arr = np.asarray(multihost_utils.process_allgather(arr)).reshape(-1, 2)
    vals = arr[arr[:, 0] < num_seeds, 1]
    return float(vals.mean()), float(vals.min()), float(vals.max())


def sweep(args: SweepArgs) -> list[dict]:
    """Every grid point, one after another. Returns the sweep.json contents (process 0)."""
    points = grid_points(args.grid)
    if len(points) > 1:
        _log(f"grid: {len(points)} points, run one after another")
    return [r for r in (run_point(args, p) for p in points) if r is not None]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (as mairl_jax.cli: 2 bad input, 3 the run stopped, 4 the run
    directory cannot be written, 130 interrupted)."""
    from mairl_jax import cli, validate

    argv = sys.argv[1:] if argv is None else list(argv)

    def checks():
        args = parse_args(argv)
        points = grid_points(args.grid)  # bad --grid specs fail before anything starts
        maybe_initialize_distributed()
        for point in points:  # every grid point's config and input files, before anything is written
            cfg = point_config(args, point)
            validate.check_config(cfg)
            validate.check_inputs(cfg)
        validate.check_run_dir(sweep_root(args))
        enable_compile_cache(args)
        return args

    try:
        args, code = cli.checked(checks)
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if code:
        return code
    results, code = cli.run_reported(lambda: sweep(args), SweepError, run_dir=sweep_root(args))
    if code:
        return code
    for r in results:
        m = r["metrics"]
        shown = " ".join(f"{k}={m[k]['mean']:.4g}±{m[k]['std']:.2g}" for k in
                         ("normalized_return", "return_mean", "reward_pearson", "reward_epic")
                         if k in m and m[k]["mean"] is not None)
        print(f"sweep {r['grid_point']}: {len(r['seeds'])} seeds {shown}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
