"""Extending a finished run, and rerunning one: in process (`cli.main`), tiny GridWorld MAIRL.

- the same command with a raised `--train.iterations` continues from the final checkpoint (no --force-new) and
  ends in the state of a run trained that long in one go (same state_digest);
- the same command unchanged says in one line that the run is finished, exit 0, and builds nothing;
- lowering `--train.iterations`, or changing anything else, is still refused as another config.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from mairl_jax import cli

# 10-iteration chunks, few evaluation episodes: the cost of a run here is compiling it.
BASE = ["--env", "gridworld", "--preset", "tiny", "--train.iters-per-chunk", "10", "--train.eval-episodes", "20"]


def _run(capsys, run_dir: Path, iterations: int, *extra: str) -> tuple[int, str, str]:
    code = cli.main([*BASE, "--run-dir", str(run_dir), "--train.iterations", str(iterations), *extra])
    out = capsys.readouterr()
    return code, out.out, out.err


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def _iterations(run_dir: Path) -> list[int]:
    return [json.loads(line)["iteration"] for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_extend_and_rerun_a_finished_run(tmp_path, capsys, monkeypatch):
    run = tmp_path / "run"
    code, out, err = _run(capsys, run, 10)
    assert code == 0, err
    first_rows = (run / "metrics.jsonl").read_text().splitlines()
    assert _summary(run)["iterations"] == 10

    # Unchanged rerun: one line, exit 0, and nothing is built (the runner is never asked for).
    monkeypatch.setattr(cli, "runner_for", lambda algo: pytest.fail("a finished run was run again"))
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    code, out, err = _run(capsys, run, 10)
    assert code == 0 and err == ""
    assert out.splitlines() == [out.strip()] and "already finished (10 iterations" in out
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before
    monkeypatch.undo()

    # Raised iterations: continues from the final checkpoint without --force-new.
    code, out, err = _run(capsys, run, 20)
    assert code == 0, err
    assert "extending the run" in out and "train.iterations 10 -> 20" in out
    assert "resumed from iteration 10" in out
    assert _iterations(run) == [10, 20] and (run / "metrics.jsonl").read_text().splitlines()[0] == first_rows[0]
    assert json.loads((run / "config.json").read_text())["train"]["iterations"] == 20
    extended = _summary(run)
    assert extended["iterations"] == 20

    # The same state as 20 iterations in one go.
    straight = tmp_path / "straight"
    code, _, err = _run(capsys, straight, 20)
    assert code == 0, err
    assert extended["state_digest"] == _summary(straight)["state_digest"]

    # Lowering the iterations (or any other change) is another config, as before.
    code, _, err = _run(capsys, run, 10)
    assert code == 2 and "made with another config" in err and "train.iterations: 20 -> 10" in err
    code, _, err = _run(capsys, run, 30, "--train.eval-episodes", "21")
    assert code == 2 and "train.eval_episodes: 20 -> 21" in err



def test_an_extend_killed_by_sigkill_before_its_first_checkpoint_leaves_the_original_command_working(
        tmp_path, capsys):
    """A real SIGKILL right after the extend rewrote config.json (rundir.FAULT_KILL_ENV, in a subprocess that
    dies before it builds anything): the original command finds its finished run again, config.json put back.

    The finished run is its config.json and summary.json (all that tells a rerun it is finished): training it
    would cost more than the rest of the test (test_extend_and_rerun_a_finished_run trains real ones)."""
    import subprocess

    from conftest import ROOT, cli_command, cli_env
    from mairl_jax.store.rundir import EXTENDING, FAULT_KILL_ENV, run_record, write_config

    run = tmp_path / "run"
    run.mkdir()
    write_config(run, run_record(cli.parse([*BASE, "--run-dir", str(run), "--train.iterations", "10"])))
    (run / "summary.json").write_text(json.dumps({"iterations": 10}))
    config = (run / "config.json").read_bytes()
    extend = cli_command(*BASE, "--run-dir", str(run), "--train.iterations", "20")
    killed = subprocess.run(extend, cwd=ROOT, env={**cli_env(), FAULT_KILL_ENV: "1"}, capture_output=True,
                            text=True, timeout=120)
    assert killed.returncode == -9, killed.stderr  # SIGKILL: no handler, no rollback ran
    assert "extending the run" in killed.stdout
    assert json.loads((run / "config.json").read_text())["train"]["iterations"] == 20  # what the kill left

    code, out, err = _run(capsys, run, 10)  # the original command: nothing of the extension was saved
    assert code == 0 and err == "" and "already finished (10 iterations" in out, err
    assert (run / "config.json").read_bytes() == config and not (run / EXTENDING).exists()
    code, out, err = _run(capsys, run, 10, "--train.eval-episodes", "21")  # a changed rerun: the diff from 10
    assert code == 2 and "train.eval_episodes: 20 -> 21" in err and "iterations" not in err
