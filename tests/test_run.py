"""End to end through the CLI as a subprocess on tiny GridWorld, where the process itself is the point:
learning and the run files, determinism across processes, SIGKILL after a checkpoint and resume, the config
guard, a bad demo file. SIGTERM, the time budget and the non-finite halt of every algorithm are in
tests/test_reliability.py (in process, with a real SIGTERM)."""
import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import ROOT, SLOW, cli_command, cli_env

# The configuration of tests/test_reliability.py's in-process runs (and of its kill -9 subprocesses): the same
# compiled programs, loaded from the persistent compilation cache by whichever test runs second.
SHORT = ("--env", "gridworld", "--preset", "tiny", "--train.iterations", "20", "--train.iters-per-chunk", "5",
         "--train.checkpoint-every", "1", "--train.eval-episodes", "50")


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def _kill_after_first_checkpoint(run_dir: Path, sig: int) -> int:
    proc = subprocess.Popen(cli_command(*SHORT, "--seed", "0", "--run-dir", str(run_dir)), cwd=ROOT, env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if list((run_dir / "checkpoints").glob("step_*")):
            break
        time.sleep(0.2)
    assert proc.poll() is None, "run ended before it could be killed"
    proc.send_signal(sig)
    proc.wait(timeout=120)
    return proc.returncode


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("straight")
    res = subprocess.run(cli_command(*SHORT, "--seed", "0", "--run-dir", str(run_dir)), cwd=ROOT, env=cli_env(),
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    return run_dir


def test_tiny_gridworld_learns_and_writes_run_files(run_cli, tmp_path):
    res = run_cli("--env", "gridworld", "--preset", "tiny", "--seed", "0", "--run-dir", str(tmp_path))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "it/s" in res.stdout and "ETA" in res.stdout
    s = _summary(tmp_path)
    # Random policy: 0 by definition; the tiny run reaches ~1.0 (measured 0.996, seed 0).
    assert s["normalized_return"] >= 0.5, s
    assert s["reward_pearson"] >= 0.7 and s["reward_epic"] <= 0.4, s
    for name in ("config.json", "metrics.jsonl", "learning_curve.png", "reward_heatmaps.png", "demos.npz"):
        assert (tmp_path / name).stat().st_size > 0, name
    for key in ("env", "algo", "seed", "iterations", "env_steps", "wall_s", "return_mean", "return_std",
                "expert_return", "random_return", "normalized_return", "state_digest"):
        assert key in s
    assert s["iterations"] == 120 and s["env_steps"] == 120 * 16 * 20


def test_same_seed_same_digest_other_seed_differs(run_cli, straight, tmp_path):
    res = run_cli(*SHORT, "--seed", "1", "--run-dir", str(tmp_path / "s1"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert _summary(tmp_path / "s1")["state_digest"] != _summary(straight)["state_digest"]
    res = run_cli(*SHORT, "--seed", "0", "--run-dir", str(tmp_path / "s0"))
    assert _summary(tmp_path / "s0")["state_digest"] == _summary(straight)["state_digest"]


# Slow-only (MAIRL_SLOW_TESTS=1), for the CI budget: tests/test_reliability.py::test_kill_9_at_random_moments_...
# SIGKILLs the same CLI (GridWorld tiny MAIRL, 20 iterations, chunks of 5, a checkpoint each) in a subprocess
# after a checkpoint (during the 2nd save, after the last chunk) and checks the resume: "resumed from iteration",
# the reference state_digest, each metrics.jsonl iteration once up to the last (experiments/kill_resume.py).
@SLOW
def test_killed_run_resumes_to_the_same_state(run_cli, straight, tmp_path):
    _kill_after_first_checkpoint(tmp_path, signal.SIGKILL)
    assert list((tmp_path / "checkpoints").glob("step_*"))
    res = run_cli(*SHORT, "--seed", "0", "--run-dir", str(tmp_path))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resumed from iteration" in res.stdout
    assert _summary(tmp_path)["state_digest"] == _summary(straight)["state_digest"]
    iters = [json.loads(l)["iteration"] for l in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert iters == sorted(set(iters)) and iters[-1] == 20  # no duplicated rows after the resume


def test_changed_config_is_refused_with_a_diff_unless_force_new(run_cli, straight, tmp_path):
    import shutil
    shutil.copy(straight / "config.json", tmp_path / "config.json")
    # a setting that changes no compiled program: the --force-new run loads straight's programs from the cache
    res = run_cli(*SHORT, "--seed", "0", "--run-dir", str(tmp_path), "--train.checkpoint-every", "2")
    assert res.returncode == 2
    assert "train.checkpoint_every: 1 -> 2" in res.stderr and "Traceback" not in res.stderr
    res = run_cli(*SHORT, "--seed", "0", "--run-dir", str(tmp_path), "--train.checkpoint-every", "2", "--force-new",
                  "--train.iterations", "10")
    assert res.returncode == 0, res.stderr[-2000:]


def test_bad_demonstration_file_is_one_line_exit_2(run_cli, tmp_path):
    import numpy as np
    bad = tmp_path / "bad.npz"
    np.savez(bad, obs=np.zeros((3, 25), np.float32))  # keys missing
    res = run_cli("--env", "gridworld", "--preset", "tiny", "--demos", str(bad), "--run-dir", str(tmp_path / "r"))
    assert res.returncode == 2
    lines = [l for l in res.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and str(bad) in lines[0], res.stderr
