"""Every algorithm with a training loop, and the sweep, through the one host loop (mairl_jax.loop), on tiny
GridWorld runs in subprocesses (as a user runs them):

  sigterm    SIGTERM during training writes a checkpoint and exits 130; the rerun resumes to the state_digest
             of an uninterrupted run (module-scoped, one per algorithm)
  budget     --train.max-minutes 0.001 stops at a chunk boundary and finalizes (summary, fewer iterations)
  nonfinite  --train.fault-nan-grad-from 5 --train.max-nonfinite 2: exit 3 (mairl, mgail: the algorithms with a
             non-finite guard); a sweep keeps going and lists the seeds under `halted`

maxent_irl and lp_irl are left out: they are one-shot tabular solvers with no training loop to interrupt.
"""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT, cli_command, cli_env

ITERATIONS, CHUNK = 20, 5
BASE = ("--env", "gridworld", "--preset", "tiny", "--seed", "0", "--train.iterations", str(ITERATIONS),
        "--train.iters-per-chunk", str(CHUNK), "--train.checkpoint-every", "1", "--train.eval-episodes", "50")
ALGO_ARGS = {"mairl": (), "mgail": (), "bc": (), "gail": (), "airl": (), "gan_gcl": ("--reward-input", "s"),
             "sweep": ()}
GUARDED = {"mairl", "mgail", "sweep"}  # the sweep: MAIRL's guard, per seed
SEEDS = 2
MARK = "progress follows each chunk"  # printed once SIGTERM/SIGINT are handled by the loop


def _command(algo: str, run_dir: Path, *extra: str) -> list[str]:
    args = [*BASE, *ALGO_ARGS[algo], *extra]
    if algo == "sweep":
        args = [a for a in args if a not in ("--seed", "0")]
        return [sys.executable, "-m", "mairl_jax.sweep", "--seeds", str(SEEDS), "--run-dir", str(run_dir), *args]
    return cli_command(*args, "--algo", algo, "--run-dir", str(run_dir))


def _run(algo: str, run_dir: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(_command(algo, run_dir, *extra), cwd=ROOT, env=cli_env(), capture_output=True, text=True,
                          timeout=600)


def _point(algo: str, run_dir: Path) -> Path:
    """Where the checkpoints are: the run dir, or the sweep's grid point."""
    return run_dir / "base" if algo == "sweep" else run_dir


def _digests(algo: str, run_dir: Path) -> dict:
    if algo == "sweep":
        return json.loads((run_dir / "base" / "sweep.json").read_text())["state_digests"]
    return {"0": json.loads((run_dir / "summary.json").read_text())["state_digest"]}


def _summaries(algo: str, run_dir: Path) -> list[dict]:
    dirs = [run_dir / "base" / f"seed_{k}" for k in range(SEEDS)] if algo == "sweep" else [run_dir]
    return [json.loads((d / "summary.json").read_text()) for d in dirs]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """{algo: digests of an uninterrupted run}, computed on first use (one run per algorithm for the module)."""
    cache = {}

    def get(algo: str) -> dict:
        if algo not in cache:
            run_dir = tmp_path_factory.mktemp(f"ref_{algo}")
            res = _run(algo, run_dir)
            assert res.returncode == 0, res.stderr[-3000:]
            cache[algo] = _digests(algo, run_dir)
        return cache[algo]
    return get


def _sigterm_during_training(algo: str, run_dir: Path) -> tuple[int, str]:
    """Starts the run, sends SIGTERM as soon as the loop handles it (during the first chunk's compile)."""
    log = run_dir.parent / f"{run_dir.name}.log"
    with log.open("w") as out:
        proc = subprocess.Popen(_command(algo, run_dir), cwd=ROOT, env=cli_env(), stdout=out, stderr=subprocess.STDOUT,
                                text=True)
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None and MARK not in log.read_text():
            time.sleep(0.01)
        assert proc.poll() is None, "run ended before it could be interrupted:\n" + log.read_text()[-3000:]
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=300)
    return proc.returncode, log.read_text()


CASES = [(algo, case) for algo in ALGO_ARGS for case in ("sigterm", "budget", "nonfinite")
         if case != "nonfinite" or algo in GUARDED]


@pytest.mark.parametrize("algo,case", CASES, ids=[f"{a}-{c}" for a, c in CASES])
def test_interrupt_budget_and_halt_through_the_host_loop(algo, case, reference, tmp_path):
    run_dir = tmp_path / "run"
    if case == "sigterm":
        code, out = _sigterm_during_training(algo, run_dir)
        assert code == 130, out[-3000:]
        assert "checkpoint written" in out, out[-3000:]
        steps = sorted(int(p.name.split("_")[1]) for p in (_point(algo, run_dir) / "checkpoints").glob("step_*"))
        assert steps and steps[-1] < ITERATIONS, steps
        res = _run(algo, run_dir)
        assert res.returncode == 0, res.stderr[-3000:]
        assert f"resumed from iteration {steps[-1]}" in res.stdout
        assert _digests(algo, run_dir) == reference(algo)
    elif case == "budget":
        res = _run(algo, run_dir, "--train.max-minutes", "0.001")
        assert res.returncode == 0, res.stderr[-3000:]
        assert "stopping early" in res.stdout
        for s in _summaries(algo, run_dir):
            assert s["iterations"] % CHUNK == 0 and s["iterations"] < ITERATIONS, s
        assert (_point(algo, run_dir) / "checkpoints").exists()
    else:
        res = _run(algo, run_dir, "--train.fault-nan-grad-from", "5", "--train.max-nonfinite", "2")
        if algo == "sweep":  # a sweep does not stop for one seed: every seed is listed as halted after chunk 2
            assert res.returncode == 0, res.stderr[-3000:]
            halted = json.loads((run_dir / "base" / "sweep.json").read_text())["halted"]
            assert halted == {str(k): 2 * CHUNK for k in range(SEEDS)}, halted
        else:
            assert res.returncode == 3, res.stderr[-3000:]
            assert "non-finite policy updates in a row" in res.stderr and "Traceback" not in res.stderr
            assert "halted at iteration 10" in res.stderr, res.stderr
