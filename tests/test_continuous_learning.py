"""Continuous control learns: the guards that keep it from breaking again (pointmass, through the CLI, in process).

Each algorithm trains once on the pure-JAX pointmass (envs/pointmass.py: a PD expert whose actions are exactly
+-1 on ~20% of the components, like the shipped HalfCheetah expert) with the `cpu` preset — the defaults a user
gets, no per-test tuning — and must reach its normalized return within the time budget of the issue (training
loop incl. compile <= 90 s on the 2-core CI machine). The thresholds are on the MEAN-ACTION policy, the
counterpart of the deterministic expert; the stochastic policy must clear a lower floor. 300 iterations
(240k env steps) is the test's budget choice; everything else is the preset.
"""
import json

import pytest

from mairl_jax import cli

CASES = {  # name: (flags, mean-action threshold, stochastic floor)
    "mairl_sa": (["--algo", "mairl", "--reward-input", "s,a"], 0.9, 0.7),
    "mairl_s": (["--algo", "mairl", "--reward-input", "s"], 0.9, 0.7),
    "airl_sa": (["--algo", "airl", "--reward-input", "s,a"], 0.8, 0.7),
    "gail": (["--algo", "gail"], 0.8, 0.5),
}
BUDGET_S = 90.0


def _train(tmp_path, name: str) -> dict:
    flags = CASES[name][0]
    run_dir = tmp_path / name
    argv = ["--env", "pointmass", "--preset", "cpu", *flags, "--seed", "0", "--run-dir", str(run_dir),
            "--train.eval-episodes", "200", "--train.iters-per-chunk", "50", "--train.iterations", "300"]
    assert cli.main(argv) == 0
    return json.loads((run_dir / "summary.json").read_text())


@pytest.mark.wall_clock  # make test runs it after the parallel part, alone on the machine
@pytest.mark.parametrize("name", list(CASES))
def test_learns_pointmass_within_budget(tmp_path, name):
    _, threshold, floor = CASES[name]
    s = _train(tmp_path, name)
    got = (s["normalized_return_mean_action"], s["normalized_return"], s["wall_s"])
    assert s["normalized_return_mean_action"] >= threshold and s["normalized_return"] >= floor, got
    assert s["wall_s"] <= BUDGET_S, got
