"""Continuous control learns: the guards that keep it from breaking again (pointmass, through the CLI).

Each algorithm trains once on the pure-JAX pointmass (envs/pointmass.py: a PD expert whose actions are exactly
+-1 on ~20% of the components, like the shipped HalfCheetah expert) with the `cpu` preset — the defaults a user
gets, no per-test tuning — and must reach its normalized return within the budget of the issue, counted in a
machine-independent unit: 300 iterations = 240k env steps (16 envs x 50 steps). The thresholds are on the
MEAN-ACTION policy, the counterpart of the deterministic expert; the stochastic policy must clear a lower floor.
The wall-clock side of the budget (<= 90 s on the 2-core CI machine) is a benchmark, not a test:
`python -m experiments.bench_guards` (a busy machine must not fail a run whose results are right).

The cases run through that script's cli.main call (the same argv), all selected ones in one subprocess, at XLA's
default optimisation level: the suite's fast-compile flags (Makefile) make 300 iterations slower to run than the
extra compile time they save (MAIRL(s,a): 107 vs 157 CPU-s on the 2-core machine). The results differ bit-wise
between optimisation levels, not in what the thresholds check (measured 0.972/0.931 vs 0.971/0.931).
"""
import json
import subprocess
import sys

import pytest

from conftest import ROOT, default_opt_env
from experiments.bench_guards import CASES, ITERATIONS

ENV_STEPS = ITERATIONS * 16 * 50  # the cpu preset's num_envs x horizon per iteration


@pytest.fixture(scope="module")
def trained(request, tmp_path_factory):
    """{case: summary.json} of every case selected in this module, trained in one subprocess."""
    names = [i.callspec.params["name"] for i in request.session.items
             if i.module is request.module and "name" in getattr(getattr(i, "callspec", None), "params", {})]
    root = tmp_path_factory.mktemp("guards")
    proc = subprocess.run([sys.executable, "-m", "experiments.bench_guards", "--cases", ",".join(names),
                           "--root", str(root), "--out", str(root / "bench.json")], cwd=ROOT,
                          env=default_opt_env(), capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    out = {}
    for name in names:
        path = root / name / "summary.json"
        out[name] = json.loads(path.read_text()) if path.exists() else (proc.stdout + proc.stderr)[-3000:]
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_learns_pointmass_within_budget(trained, name):
    _, threshold, floor = CASES[name]
    s = trained[name]
    assert isinstance(s, dict), s  # no summary.json: the run failed (its output)
    got = (s["normalized_return_mean_action"], s["normalized_return"], s["iterations"], s["env_steps"])
    assert s["normalized_return_mean_action"] >= threshold and s["normalized_return"] >= floor, got
    assert s["iterations"] == ITERATIONS and s["env_steps"] == ENV_STEPS, got  # the budget, in env steps
