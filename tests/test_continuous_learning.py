"""Continuous control learns: the guards that keep it from breaking again (pointmass, through the CLI, in process).

Each algorithm trains once on the pure-JAX pointmass (envs/pointmass.py: a PD expert whose actions are exactly
+-1 on ~20% of the components, like the shipped HalfCheetah expert) with the `cpu` preset — the defaults a user
gets, no per-test tuning — and must reach its normalized return within the budget of the issue, counted in a
machine-independent unit: 300 iterations = 240k env steps (16 envs x 50 steps). The thresholds are on the
MEAN-ACTION policy, the counterpart of the deterministic expert; the stochastic policy must clear a lower floor.
The wall-clock side of the budget (<= 90 s on the 2-core CI machine) is a benchmark, not a test:
`python -m experiments.bench_guards` (a busy machine must not fail a run whose results are right).
"""
import json

import pytest

from experiments.bench_guards import CASES, ITERATIONS, argv
from mairl_jax import cli

ENV_STEPS = ITERATIONS * 16 * 50  # the cpu preset's num_envs x horizon per iteration


def _train(tmp_path, name: str) -> dict:
    run_dir = tmp_path / name
    assert cli.main(argv(name, run_dir)) == 0
    return json.loads((run_dir / "summary.json").read_text())


@pytest.mark.parametrize("name", list(CASES))
def test_learns_pointmass_within_budget(tmp_path, name):
    _, threshold, floor = CASES[name]
    s = _train(tmp_path, name)
    got = (s["normalized_return_mean_action"], s["normalized_return"], s["iterations"], s["env_steps"])
    assert s["normalized_return_mean_action"] >= threshold and s["normalized_return"] >= floor, got
    assert s["iterations"] == ITERATIONS and s["env_steps"] == ENV_STEPS, got  # the budget, in env steps
