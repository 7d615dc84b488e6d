"""What the table scripts (experiments/table1_gridworld.py, table2_mujoco.py, table3_ur5.py) share: where the
repository and its records are, provenance (commit, device), running one CLI process, and the statistics over
seeds (mean and std, a 95 % bootstrap CI of the mean, the interquartile mean).

    fmt(stat)            "mean ± std" of a {mean, std} record, n/a for None
    stat(summaries, k)   {mean, std} of summaries[*][k] (None if any lacks it)
    bootstrap_ci(x)      95 % percentile-bootstrap CI of the mean over seeds (numpy, fixed seed, 10k resamples)
    iqm(x)               interquartile mean (rliable's: scipy.stats.trim_mean(x, 0.25), implemented here)
    seed_stats(x)        {mean, std, ci95, iqm, n} of the values over seeds
    run_one(cmd, rdir)   one CLI process; (summary, failure, seconds)
    run_many(cmd, rdirs) one process writing several runs (a sweep); ([(summary, failure)], seconds)
    parent_on_cpu()      this process's own JAX on the CPU, its runs' environment unchanged
    probe_device()       {backend, device} of this machine from a child process (the parent never holds an
                         accelerator its runs need)
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from experiments.provenance import device, git_commit  # noqa: F401  (re-exported: the tables import them here)
from mairl_jax.run.inputs import EXPERTS_DIR

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
EXPERTS = EXPERTS_DIR
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


def fmt(stat, digits=2) -> str:
    """'mean ± std' of a {mean, std} record; n/a for None."""
    return "n/a" if stat is None else f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def rel(path) -> str:
    """path relative to the repository root where it lies inside it, else as given."""
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def stat(summaries: list[dict], key: str):
    """{mean, std} of summaries[*][key]; None if there are none or one lacks the key."""
    vals = [s[key] for s in summaries if s.get(key) is not None]
    if not vals or len(vals) != len(summaries):
        return None
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals))}


def bootstrap_ci(values, level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED):
    """(lo, hi): the percentile bootstrap CI of the mean over `values` (seeds): `resamples` draws of len(values)
    values with replacement (numpy's default_rng(seed), so the same values give the same CI), the
    (1 - level) / 2 and (1 + level) / 2 percentiles of their means. None for no values."""
    x = np.asarray([v for v in values if v is not None], np.float64)
    if x.size == 0:
        return None
    idx = np.random.default_rng(seed).integers(0, x.size, size=(resamples, x.size))
    lo, hi = np.percentile(x[idx].mean(axis=1), [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def iqm(values):
    """Interquartile mean: the mean of the values left after cutting floor(n / 4) from each end of the sorted
    values (rliable's aggregate_iqm = scipy.stats.trim_mean(x, 0.25); n < 4: the plain mean). None for none."""
    x = np.sort(np.asarray([v for v in values if v is not None], np.float64))
    if x.size == 0:
        return None
    k = int(0.25 * x.size)
    return float(x[k:x.size - k].mean())


def seed_stats(values) -> dict | None:
    """{mean, std, ci95: [lo, hi], iqm, n} of the non-None values over seeds; None if there are none."""
    x = [float(v) for v in values if v is not None]
    if not x:
        return None
    return {"mean": float(np.mean(x)), "std": float(np.std(x)), "ci95": list(bootstrap_ci(x)), "iqm": iqm(x),
            "n": len(x)}


def fmt_ci(s, digits=2) -> str:
    """'mean [lo, hi]' of a seed_stats record; n/a for None."""
    if s is None:
        return "n/a"
    lo, hi = s["ci95"]
    return f"{s['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


# Variables this process changed for itself only: {name: the value its children get (None: unset)}.
_CHILD_ENV: dict[str, str | None] = {}


def parent_on_cpu() -> None:
    """Makes this process's own JAX (parsing configs for labels and --reuse: cli.parse initialises a backend)
    run on the CPU while the runs it starts see the environment as it was: a parent holding the accelerator would
    preallocate most of its memory under its runs. Call before anything imports jax; a no-op after."""
    if "jax" in sys.modules or "JAX_PLATFORMS" in _CHILD_ENV:
        return
    _CHILD_ENV["JAX_PLATFORMS"] = os.environ.get("JAX_PLATFORMS")
    os.environ["JAX_PLATFORMS"] = "cpu"


def child_env() -> dict:
    """The environment of a run: ours as it was before parent_on_cpu, with the repository on PYTHONPATH."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    for key, value in _CHILD_ENV.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def run_dir(runs_dir, env: str, algo: str, reward_input: str, seed) -> Path:
    """The run directory of one (env, method, seed): RUNS/ENV/ALGO-RI-sSEED (RI without its comma)."""
    return Path(runs_dir) / env / f"{algo}-{reward_input.replace(',', '')}-s{seed}"


def run_one(cmd: list[str], rdir: Path, tail: int = 10) -> tuple[dict | None, dict | None, float]:
    """Runs one CLI process. Returns (summary, None, seconds), or (None, failure, seconds) where failure holds
    the return code and the last `tail` stderr lines (a run that exits 0 without a summary.json also fails)."""
    ((summary, failure),), secs = run_many(cmd, [rdir], tail)
    return summary, failure, secs


def run_many(cmd: list[str], rdirs: list[Path], tail: int = 10) -> tuple[list[tuple], float]:
    """Runs one process that writes a summary.json into each of rdirs (a sweep: one per seed). Returns
    ([(summary, None) or (None, failure) per rdir], seconds); run_one's failures."""
    for rdir in rdirs:
        (rdir / "summary.json").unlink(missing_ok=True)  # never read a previous run's summary back
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=ROOT, env=child_env(), capture_output=True, text=True)
    secs = time.time() - t0
    outcomes = []
    for rdir in rdirs:
        stderr = proc.stderr
        try:
            if proc.returncode == 0:
                outcomes.append((json.loads((rdir / "summary.json").read_text()), None))
                continue
        except (OSError, ValueError) as err:
            stderr += f"\n(tables) no readable summary.json in {rdir}: {err}"
        lines = (stderr.strip() or proc.stdout.strip()).splitlines()
        outcomes.append((None, {"returncode": proc.returncode, "stderr_tail": lines[-tail:], "process_s": secs}))
    return outcomes, secs


_PROBE = ("import json, jax; from experiments.provenance import device; "
          "print(json.dumps({'backend': jax.default_backend(), 'device': device()}))")


def probe_device() -> dict:
    """{backend, device} of this machine as a run would see it, from a child process (with
    XLA_PYTHON_CLIENT_PREALLOCATE=false), so that this process never initialises JAX on an accelerator its
    runs need. {backend: 'unknown', device: 'unknown (...)'} if the child fails."""
    env = {**child_env(), "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    proc = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=env, capture_output=True, text=True)
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        last = (proc.stderr.strip().splitlines() or [""])[-1]
        return {"backend": "unknown", "device": f"unknown ({last})"}
