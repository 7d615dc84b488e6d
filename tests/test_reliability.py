"""Every algorithm with a training loop, and the sweep, through the one host loop (mairl_jax.run.loop), on tiny
GridWorld runs, IN PROCESS (cli.main / sweep.main, as the CLI calls them; tests/test_run.py has the
subprocess SIGTERM / SIGKILL cases where the process itself is the point):

  sigterm    a real SIGTERM to this process, sent the moment the loop says its handlers are in place (during
             the first chunk's compile), writes a checkpoint and returns 130; the rerun resumes to the
             state_digest of an uninterrupted run (module-scoped, one per algorithm)
  budget     --train.max-minutes 0.001 stops at a chunk boundary and finalizes (summary, fewer iterations)
  nonfinite  MAIRL_FAULT_NAN_GRAD_FROM=5 --train.max-nonfinite 2: exit 3 (mairl, mgail: the algorithms with a
             non-finite guard); a sweep keeps going and lists the seeds under `halted`

maxent_irl and lp_irl are left out: they are one-shot tabular solvers with no training loop to interrupt.

  kill -9    experiments/kill_resume.py reduced: 3 SIGKILLs of a GridWorld tiny MAIRL run in a subprocess (at a
             random moment, during a checkpoint save, during finalize), each resumed to the reference state_digest
             (the run of this module's mairl cases, whose compiled programs the subprocesses load)
"""
import io
import json
import os
import signal
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

from conftest import SLOW
from mairl_jax import cli
from mairl_jax.core.trainer import FAULT_ENV
from mairl_jax.sweep import command as sweep

ITERATIONS, CHUNK = 20, 5
BASE = ("--env", "gridworld", "--preset", "tiny", "--seed", "0", "--train.iterations", str(ITERATIONS),
        "--train.iters-per-chunk", str(CHUNK), "--train.checkpoint-every", "1", "--train.eval-episodes", "50")
ALGO_ARGS = {"mairl": (), "mgail": (), "bc": (), "gail": (), "airl": (), "gan_gcl": ("--reward-input", "s"),
             "sweep": ()}
GUARDED = {"mairl", "mgail", "sweep"}  # the sweep: MAIRL's guard, per seed
SEEDS = 2
MARK = "progress follows each chunk"  # printed once SIGTERM/SIGINT are handled by the loop


class _Out(io.StringIO):
    """stdout that sends SIGTERM to this process when the loop's MARK line is written (once)."""

    def __init__(self, signal_on_mark: bool):
        super().__init__()
        self.armed = signal_on_mark

    def write(self, s):
        if self.armed and MARK in s:
            self.armed = False
            os.kill(os.getpid(), signal.SIGTERM)  # the Python-level handler runs right after this write
        return super().write(s)


class Result(NamedTuple):
    returncode: int
    stdout: str
    stderr: str


def _run(algo: str, run_dir: Path, *extra: str, signal_on_mark: bool = False) -> Result:
    """Exit code, stdout and stderr of the CLI's main (or the sweep's), called in this process."""
    args = [*BASE, *ALGO_ARGS[algo], *extra]
    out, err = _Out(signal_on_mark), io.StringIO()
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = out, err
    try:
        if algo == "sweep":
            args = [a for a in args if a not in ("--seed", "0")]
            code = sweep.main(["--seeds", str(SEEDS), "--run-dir", str(run_dir), *args])
        else:
            code = cli.main([*args, "--algo", algo, "--run-dir", str(run_dir)])
    finally:
        sys.stdout, sys.stderr = saved
    return Result(code, out.getvalue(), err.getvalue())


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


# Slow-only (MAIRL_SLOW_TESTS=1), for the CI budget: the cases whose harness another case already runs through
# the same code (mgail: trainer.Mairl with another D; gail / gan_gcl: adversarial_ppo's harness as airl's). Each
# costs its algorithm's compile; tests/test_baselines.py runs those three harnesses' chunks (what the loop calls), and
# tests/test_reward_load.py makes and loads gail's and gan_gcl's run dirs.
SLOW_CASES = {(algo, case) for algo in ("mgail", "gail", "gan_gcl") for case in ("sigterm", "budget", "nonfinite")}
CASES = [pytest.param(algo, case, id=f"{algo}-{case}", marks=[SLOW] if (algo, case) in SLOW_CASES else [])
         for algo in ALGO_ARGS for case in ("sigterm", "budget", "nonfinite") if case != "nonfinite" or algo in GUARDED]


@pytest.mark.parametrize("algo,case", CASES)
def test_interrupt_budget_and_halt_through_the_host_loop(algo, case, reference, tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    if case == "sigterm":
        res = _run(algo, run_dir, signal_on_mark=True)
        assert res.returncode == 130, (res.stdout + res.stderr)[-3000:]
        assert "checkpoint written" in res.stderr, res.stderr[-3000:]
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
        assert all("return_mean" in s and "state_digest" in s for s in _summaries(algo, run_dir))  # finalized
    else:
        monkeypatch.setenv(FAULT_ENV, "5")  # read when the update is traced: a program of its own
        res = _run(algo, run_dir, "--train.max-nonfinite", "2")
        if algo == "sweep":  # a sweep does not stop for one seed: every seed is listed as halted after chunk 2
            assert res.returncode == 0, res.stderr[-3000:]
            halted = json.loads((run_dir / "base" / "sweep.json").read_text())["halted"]
            assert halted == {str(k): 2 * CHUNK for k in range(SEEDS)}, halted
        else:
            assert res.returncode == 3, res.stderr[-3000:]
            assert "non-finite policy updates in a row" in res.stderr and "Traceback" not in res.stderr
            assert "halted at iteration 10" in res.stderr, res.stderr
            # skipped updates are counted in the metrics rows; the newest checkpoint is the last good one
            rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
            assert rows[0]["nonfinite"] == 0 and rows[-1]["nonfinite"] == CHUNK, rows
            steps = sorted(int(p.name.split("_")[1]) for p in (run_dir / "checkpoints").glob("step_*"))
            assert steps[-1] == CHUNK, steps


def test_kill_9_at_random_moments_resumes_to_the_same_state(tmp_path):
    """The reduced, seeded kill_resume: every trial is killed while running and resumes to the reference state."""
    from conftest import CACHE
    from experiments import kill_resume

    out = tmp_path / "kills.json"
    env = {"JAX_COMPILATION_CACHE_DIR": str(CACHE)}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        # this module's iterations / chunk / evaluation (the 4 checkpoints the `save` moment needs): the CLI
        # processes load the programs the in-process mairl runs above put in the compilation cache
        code = kill_resume.main(["--trials", "3", "--seed", "0", "--cases", "gridworld-mairl", "--no-warm",
                                 "--args", " ".join(BASE[BASE.index("--train.iterations"):]),
                                 "--root", str(tmp_path / "runs"), "--out", str(out)])
    finally:
        for k, v in saved.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    record = json.loads(out.read_text())
    assert code == 0 and record["ok"] == record["trials"] == 3, record["results"]
    assert [r["moment"] for r in record["results"]] == ["random", "save", "finalize"]
    saves = [r for r in record["results"] if r["moment"] == "save"]
    assert all(r["killed"] and r["moment_reached"] for r in saves), saves
    # killed after a checkpoint (seed 0: the 2nd save; the last chunk): resumed from it, each metrics row once
    # (tests/test_run.py's SIGKILL-after-the-first-checkpoint case is slow-only for this)
    later = [r for r in record["results"] if r["moment"] in ("save", "finalize")]
    assert all(r["resumed"] and r["rows_ok"] for r in later), later
