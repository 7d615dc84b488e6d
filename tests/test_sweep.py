"""Tests for mairl_jax.sweep: vmapped seeds sharded over devices vs single runs, padding, files, aggregates.

The end-to-end part runs in two subprocesses (in parallel; they share a persistent compilation cache) with
XLA_FLAGS=--xla_force_host_platform_device_count=2 set before JAX is imported: this file doubles as their
script (`python tests/test_sweep.py sweep|single OUT`).

What equality holds (measured, CPU): the vmapped program is not bitwise equal to the single-run program,
sharded or not (XLA compiles the batched optimiser update 1 ulp differently, and Adam amplifies that in
parameters without a true gradient), so state digests differ. The tests therefore check that (1) the data
each seed collects (replay buffer, env states, PRNG key, counters) is bitwise equal, (2) the learned policy,
reward and dynamics model agree within float tolerance, (3) two sweeps on the same devices are bitwise equal.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SLOW

SEEDS = 2
DEVICES = 2  # two CPU devices: the mesh, one seed per device, padding and the unsharded vmap (cheap on CI)
ITERATIONS = 10
# The affine attention F (GridWorld's preset default; pinned here so the check does not move with it): with the
# paper's embedding F's next-cell probabilities drift up to 0.053 between sharded and single runs after 10
# iterations (measured; data still bitwise equal, pi and g within 1e-5), which would hide the sweep-machinery
# check below behind F's rounding sensitivity.
ARGS = ["--env", "gridworld", "--preset", "tiny", "--train.iterations", str(ITERATIONS),
        "--train.iters_per_chunk", "5", "--dynamics.embedding", "affine"]
# Policy probabilities and rewards agree to ~1e-7 after 10 iterations (measured); the dynamics model's
# next-cell probabilities drift more (up to ~2e-3): rounding noise moves its softmax-invariant parameters.
ATOL = {"pi": 1e-5, "g": 1e-5, "g_ema": 1e-5, "F": 2e-2}


# --------------------------------------------------------------------------------------------------------------
# Worker side (a fresh process with DEVICES CPU devices)
# --------------------------------------------------------------------------------------------------------------

def _record(algo, state) -> dict[str, np.ndarray]:
    """One seed's state as numpy: the learned functions on every cell, and the collected data leaves."""
    import jax
    import jax.numpy as jnp

    from mairl_jax.run import evaluate

    n, a = algo.env.spec.obs_dim, algo.env.spec.act_dim
    eye = jnp.eye(n)
    cells, acts = jnp.repeat(eye, a, axis=0), jnp.tile(jnp.eye(a), (n, 1))
    out = {
        "fn/pi": np.asarray(algo.policy.probs(state.policy_params, state.norm.obs(eye))),
        "fn/g": evaluate.learned_state_reward(algo.disc, state.disc_params, state.norm, n, a),
        "fn/g_ema": evaluate.learned_state_reward(algo.disc, state.disc_ema, state.norm, n, a),
        "fn/F": np.asarray(algo.dynamics.predict_next(state.dyn_params, algo.dynamics.initial_carry((n * a,)),
                                                      cells, acts, state.norm)[1]),
    }
    data = {"buffer": state.buffer, "env_state": state.env_state, "key": state.key, "iteration": state.iteration,
            "env_steps": state.env_steps, "nonfinite": state.nonfinite}
    for path, leaf in jax.tree_util.tree_flatten_with_path(data)[0]:
        out["data/" + jax.tree_util.keystr(path)] = np.asarray(leaf)
    return out


def _save(path: Path, per_seed: dict[int, dict]) -> None:
    np.savez(path, **{f"{k}|{name}": v for k, rec in per_seed.items() for name, v in rec.items()})


def _setup(cfg):
    from mairl_jax import data
    from mairl_jax.run.inputs import expert_demos, make_env
    from mairl_jax.core.trainer import Mairl

    env = make_env(cfg)
    return Mairl(cfg, env), data.to_transitions(expert_demos(cfg, env))


def _worker_sweep(out: Path) -> None:
    """Sharded sweep of SEEDS seeds, one seed fewer (padded to SEEDS), a rerun (resume); final states as npz."""
    import shutil

    import jax

    from mairl_jax.store import checkpoint as ckpt
    from mairl_jax.sweep import command as sweep

    assert len(jax.devices()) == DEVICES
    timings = {}
    for name, seeds in (("sharded", SEEDS), ("padded", SEEDS - 1), ("sharded", SEEDS)):
        t0 = time.time()
        rc = sweep.main(["--seeds", str(seeds), "--run-dir", str(out / name), *ARGS])
        assert rc == 0, f"sweep {name} exited {rc}"
        timings.setdefault(name, []).append(time.time() - t0)
        if name == "sharded" and not (out / "first_sweep.json").exists():
            shutil.copy(out / name / "base" / "sweep.json", out / "first_sweep.json")
    args = sweep.parse_args(["--seeds", str(SEEDS), "--run-dir", str(out / "sharded"), *ARGS])
    algo, expert = _setup(sweep.point_config(args, sweep.GridPoint()))
    program = sweep.SeedSweep(algo, expert, SEEDS)
    with ckpt.CheckpointStore(out / "sharded" / "base" / "checkpoints") as store:
        step, state = store.restore_latest(program.init_state())
    assert step == ITERATIONS
    _save(out / "sharded.npz", {k: _record(algo, s) for k, s in program.seed_states(state)})
    (out / "timings_sweep.json").write_text(json.dumps(timings))


def _worker_single(out: Path) -> None:
    """SEEDS single runs (runner.run) and the unsharded vmap (all seeds on one device); final states as npz."""
    import jax

    from mairl_jax.store import checkpoint as ckpt
    from mairl_jax.cli import parse
    from mairl_jax.run.runner import run
    from mairl_jax.sweep.command import SeedSweep

    timings = {}
    singles = {}
    for k in range(SEEDS):
        t0 = time.time()
        cfg = parse([*ARGS, "--seed", str(k), "--run-dir", str(out / f"single_{k}")])
        run(cfg)
        algo, expert = _setup(cfg)
        target = algo.init(jax.random.split(jax.random.PRNGKey(k))[0], expert)
        with ckpt.CheckpointStore(Path(cfg.run_dir) / "checkpoints") as store:
            step, state = store.restore_latest(target)
        assert step == ITERATIONS
        singles[k] = _record(algo, state)
        timings[f"single_{k}"] = time.time() - t0
    _save(out / "single.npz", singles)
    if not os.environ.get("MAIRL_SLOW_TESTS"):  # test_sharded_matches_unsharded_vmap is slow-only
        (out / "timings_single.json").write_text(json.dumps(timings))
        return

    t0 = time.time()
    program = SeedSweep(algo, expert, SEEDS, jax.devices()[:1])
    state = program.init_state()
    while int(np.asarray(state.iteration)[0]) < ITERATIONS:
        state, _ = program.step(state)
    _save(out / "unsharded.npz", {k: _record(algo, s) for k, s in program.seed_states(state)})
    timings["unsharded"] = time.time() - t0
    (out / "timings_single.json").write_text(json.dumps(timings))


# --------------------------------------------------------------------------------------------------------------
# Test side
# --------------------------------------------------------------------------------------------------------------

def _load(path: Path) -> dict[int, dict[str, np.ndarray]]:
    out: dict[int, dict] = {}
    with np.load(path) as z:
        for key in z.files:
            seed, name = key.split("|", 1)
            out.setdefault(int(seed), {})[name] = z[key]
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Runs both workers in parallel; returns the output directory."""
    out = tmp_path_factory.mktemp("sweep")
    xla_flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={DEVICES}"
    env = {**os.environ, "XLA_FLAGS": xla_flags, "JAX_PLATFORMS": "cpu",
           "JAX_COMPILATION_CACHE_DIR": str(out / "jax_cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1", "PYTHONWARNINGS": "ignore"}
    procs = {}
    for role in ("sweep", "single"):
        log = open(out / f"{role}.log", "w")
        procs[role] = (subprocess.Popen([sys.executable, __file__, role, str(out)], env=env, stdout=log,
                                        stderr=subprocess.STDOUT, cwd=Path(__file__).resolve().parent.parent), log)
    for role, (proc, log) in procs.items():
        try:
            rc = proc.wait(timeout=900)
        finally:
            if proc.poll() is None:
                proc.kill()
            log.close()
        assert rc == 0, f"worker {role} exited {rc}:\n" + (out / f"{role}.log").read_text()[-4000:]
    return out


def _compare(a: dict, b: dict, label: str) -> dict[str, float]:
    """Data leaves bitwise equal, learned functions within ATOL; returns the largest function differences."""
    assert a.keys() == b.keys()
    worst = {}
    for name in a:
        if name.startswith("data/"):
            assert np.array_equal(a[name], b[name]), f"{label}: {name} differs"
        else:
            diff = float(np.max(np.abs(a[name].astype(np.float64) - b[name])))
            assert diff <= ATOL[name[3:]], f"{label}: {name} differs by {diff}"
            worst[name] = diff
    return worst


def _summary(path: Path) -> dict:
    return json.loads((path / "summary.json").read_text())


def test_sharded_sweep_matches_single_runs(runs):
    sharded, single = _load(runs / "sharded.npz"), _load(runs / "single.npz")
    assert sorted(sharded) == sorted(single) == list(range(SEEDS))
    for k in range(SEEDS):
        _compare(sharded[k], single[k], f"seed {k} sharded vs single")
        s_sweep = _summary(runs / "sharded" / "base" / f"seed_{k}")
        s_single = _summary(runs / f"single_{k}")
        for key in ("iterations", "env_steps", "seed", "expert_return", "random_return", "nonfinite_updates"):
            assert s_sweep[key] == s_single[key], (k, key)
        for key in ("return_mean", "return_mean_action", "reward_pearson", "reward_epic"):
            assert s_sweep[key] == pytest.approx(s_single[key], abs=1e-4), (k, key)
        rows = [[json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
                for d in (runs / "sharded" / "base" / f"seed_{k}", runs / f"single_{k}")]
        assert [(r["iteration"], r["env_steps"], r["return_mean"]) for r in rows[0]] == \
               [(r["iteration"], r["env_steps"], r["return_mean"]) for r in rows[1]]
        assert [sorted(r) for r in rows[0]] == [sorted(r) for r in rows[1]]  # the same fields as runner's rows
        config = json.loads((runs / "sharded" / "base" / f"seed_{k}" / "config.json").read_text())
        assert config["seed"] == k


# Slow-only, for the CI budget: the one-device vmapped program against single runs is in CI through
# test_adversarial_ppo_sweeps_like_single_runs (GAN-GCL), and MAIRL's one-device sweep through test_reliability's
# sweep cases; this adds MAIRL's sharded-vs-unsharded equality (one more compile of the vmapped chunk).
@SLOW
def test_sharded_matches_unsharded_vmap(runs):
    sharded, unsharded = _load(runs / "sharded.npz"), _load(runs / "unsharded.npz")
    assert sorted(unsharded) == list(range(SEEDS))
    for k in range(SEEDS):
        _compare(sharded[k], unsharded[k], f"seed {k} sharded vs unsharded")


def test_seed_count_not_a_multiple_of_devices_is_padded(runs):
    log = (runs / "sweep.log").read_text()
    assert f"padding {SEEDS - 1} seeds to {SEEDS} (a multiple of {DEVICES} devices)" in log
    padded = json.loads((runs / "padded" / "base" / "sweep.json").read_text())
    first = json.loads((runs / "first_sweep.json").read_text())
    assert padded["seeds"] == list(range(SEEDS - 1)) and padded["padded_seeds"] == [SEEDS - 1]
    assert padded["computed_seeds"] == SEEDS and padded["devices"] == DEVICES
    assert not (runs / "padded" / "base" / f"seed_{SEEDS - 1}").exists()
    # The same program on the same devices: the real seeds are bitwise those of the full sweep.
    for k in range(SEEDS - 1):
        assert padded["state_digests"][str(k)] == first["state_digests"][str(k)]
    assert len(padded["metrics"]["return_mean"]["values"]) == SEEDS - 1


def test_sweep_files_and_aggregates(runs):
    point = runs / "sharded" / "base"
    result = json.loads((point / "sweep.json").read_text())
    assert result["seeds"] == list(range(SEEDS)) and result["padded_seeds"] == []
    assert result["devices"] == DEVICES and result["iterations"] == ITERATIONS
    for name in ("config.json", "demos.npz", "learning_curves.png"):
        assert (point / name).stat().st_size > 0, name
    summaries = []
    for k in range(SEEDS):
        d = point / f"seed_{k}"
        for name in ("config.json", "metrics.jsonl", "summary.json", "learning_curve.png", "reward_heatmaps.png"):
            assert (d / name).stat().st_size > 0, (k, name)
        summaries.append(_summary(d))
        assert result["state_digests"][str(k)] == summaries[-1]["state_digest"]
    metrics = result["metrics"]
    for name in ("return_mean", "normalized_return", "reward_pearson", "reward_epic", "iterations", "wall_s"):
        vals = np.asarray([s[name] for s in summaries], np.float64)
        agg = metrics[name]
        assert agg["values"] == pytest.approx(vals.tolist())
        assert agg["n"] == SEEDS
        assert (agg["mean"], agg["std"], agg["min"], agg["max"]) == pytest.approx(
            (vals.mean(), vals.std(), vals.min(), vals.max()))
    assert "seed" not in metrics and "state_digest" not in metrics


def test_rerun_resumes_and_reproduces(runs):
    log = (runs / "sweep.log").read_text()
    assert f"resumed from iteration {ITERATIONS}" in log
    first = json.loads((runs / "first_sweep.json").read_text())
    again = json.loads((runs / "sharded" / "base" / "sweep.json").read_text())
    assert again["resumed_from"] == ITERATIONS and first["resumed_from"] is None
    assert again["state_digests"] == first["state_digests"]
    assert again["metrics"]["return_mean"]["values"] == first["metrics"]["return_mean"]["values"]


# --------------------------------------------------------------------------------------------------------------
# Fast in-process checks (no training)
# --------------------------------------------------------------------------------------------------------------

def test_grid_points_product_names_and_errors():
    from mairl_jax.sweep import command as sweep

    points = sweep.grid_points(["train.entropy_weight=0.1,1.0", "disc.lr=1e-3,3e-4"])
    assert [p.name for p in points] == [
        "train.entropy_weight=0.1__disc.lr=1e-3", "train.entropy_weight=0.1__disc.lr=3e-4",
        "train.entropy_weight=1.0__disc.lr=1e-3", "train.entropy_weight=1.0__disc.lr=3e-4"]
    assert points[1].argv() == ["--train.entropy_weight", "0.1", "--disc.lr", "3e-4"]
    assert [p.name for p in sweep.grid_points([])] == ["base"]
    for bad in (["train.nope=1"], ["train=1"], ["seed=1,2"], ["disc.lr"], ["disc.lr=1", "disc.lr=2"]):
        with pytest.raises(sweep.SweepError):
            sweep.grid_points(bad)


def test_point_config_applies_overrides(tmp_path):
    from mairl_jax.sweep import command as sweep

    args = sweep.parse_args(["--seeds", "2", "--run-dir", str(tmp_path), "--grid", "train.num_envs=8", *ARGS])
    assert args.seeds == 2 and args.cli_argv == tuple(ARGS)
    (point,) = sweep.grid_points(args.grid)
    cfg = sweep.point_config(args, point)
    assert cfg.train.num_envs == 8 and cfg.train.iterations == ITERATIONS and cfg.preset == "tiny"
    assert cfg.run_dir == str(tmp_path / "train.num_envs=8")
    default = sweep.parse_args(["--seeds", "2", "--env", "gridworld"])
    assert sweep.sweep_root(default) == Path("runs/sweep-gridworld-mairl")


def test_bad_arguments_exit_2(capsys):
    from mairl_jax.sweep import command as sweep

    assert sweep.main(["--seeds", "2", "--seed", "3"]) == 2
    assert sweep.main(["--env", "gridworld"]) == 2
    assert sweep.main(["--seeds", "2", "--compile-cache", "off", "--grid", "train.bogus=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)


def test_padded_count_and_aggregate():
    from mairl_jax.sweep import command as sweep

    assert [sweep.padded_count(s, 4) for s in (1, 3, 4, 5, 8)] == [4, 4, 4, 8, 8]
    assert sweep.padded_count(5, 1) == 5
    agg = sweep.aggregate({0: {"seed": 0, "a": 1.0, "b": float("nan"), "s": "x", "ok": True},
                           1: {"seed": 1, "a": 3, "b": 2.0, "s": "y", "ok": False}})
    assert set(agg) == {"a", "b"}
    assert agg["a"] == {"mean": 2.0, "std": 1.0, "min": 1.0, "max": 3.0, "n": 2, "values": [1.0, 3.0]}
    assert agg["b"]["values"] == [None, 2.0] and agg["b"]["n"] == 1 and agg["b"]["mean"] == 2.0


def test_cluster_detection():
    from mairl_jax.sweep import command as sweep

    assert sweep.cluster_detected({}) is None
    slurm = {"SLURM_JOB_ID": "1", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_PROCID": "0", "SLURM_LOCALID": "0"}
    assert sweep.cluster_detected({**slurm, "SLURM_NTASKS": "1"}) is None  # a one-task job is a single process
    assert sweep.cluster_detected({**slurm, "SLURM_NTASKS": "2"}) == "slurm"
    assert sweep.cluster_detected({"OMPI_MCA_orte_hnp_uri": "x", "OMPI_COMM_WORLD_SIZE": "4"}) == "ompi"
    assert sweep.cluster_detected({"JAX_COORDINATOR_ADDRESS": "h:1234", "JAX_NUM_PROCESSES": "2"}) == "env"
    assert sweep.cluster_detected({"JAX_COORDINATOR_ADDRESS": "h:1234"}) is None


def test_adversarial_ppo_sweeps_like_single_runs():
    """GAN-GCL (the adversarial-PPO harness with its own D data) under the sweep's vmap: each seed's initial state
    is bitwise a single run's, and after one chunk its PPO and D parameters agree with the single run's within
    float tolerance (as MAIRL's, above). GAIL and AIRL share the harness: their programs exist."""
    import jax

    from mairl_jax import algos, data
    from mairl_jax.baselines.dispatch import harness_for
    from mairl_jax.cli import parse
    from mairl_jax.run.inputs import expert_demos, make_env
    from mairl_jax.sweep.program import SeedSweep, seed_keys

    def built(algo):
        cfg = parse(["--env", "pointmass", "--algo", algo, "--preset", "tiny", "--train.iters-per-chunk", "2"])
        env = make_env(cfg)
        demos = expert_demos(cfg, env)
        return harness_for(cfg, env, demos, data.to_transitions(demos))

    assert all(algos.supports(a, algos.SWEEP) and built(a).program is not None for a in ("gail", "airl"))
    harness = built("gan_gcl")
    program = SeedSweep(None, None, SEEDS, jax.devices()[:1], harness=harness)
    swept, _ = program.step(program.init_state())
    key_init = seed_keys(range(SEEDS))[0]
    for k in range(SEEDS):
        init = harness.init(jax.numpy.asarray(key_init[k]))
        assert jax.tree.all(jax.tree.map(lambda a, b: np.array_equal(a[k], b), program.init_state(), init))
        single, _ = harness.chunk(init)
        mine = program.seed_state(swept, k)
        for part in ("ppo", "disc_params"):
            close = jax.tree.map(lambda a, b: np.allclose(a, b, rtol=1e-4, atol=1e-5), getattr(mine, part),
                                 getattr(single, part))
            assert jax.tree.all(close), f"seed {k}: {part} differs from the single run's"


if __name__ == "__main__":
    role, out_dir = sys.argv[1], Path(sys.argv[2])
    {"sweep": _worker_sweep, "single": _worker_single}[role](out_dir)
