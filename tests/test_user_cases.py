"""What users found (issue 31, "Nothing flaky, nothing lost"), each case through the CLI (or the sweep) in process.

Every case asserts its exit code, exactly one line on its stream (stderr for a refusal, stdout for "already
finished"), no traceback, that nothing was jitted (so nothing compiled or trained: jax.jit is watched, not
timed) and that the tmp tree is as it was — a rewritten config.json put back included. The full-disk case
trains for real (one tiny GridWorld chunk) and checks the previous checkpoint stays the resume point.
"""
from __future__ import annotations

import dataclasses
import errno
import json
import os
import signal
import subprocess
import sys
import typing
from pathlib import Path

import jax
import numpy as np
import pytest

from envs import registry
from mairl_jax import cli
from mairl_jax.run import memory
from mairl_jax.sweep import command as sweep
from mairl_jax.run import runner as runner_module
from mairl_jax.store.rundir import run_record, write_config
from _fs import tree

registry.names()
BASE = ["--preset", "tiny", "--env", "gridworld"]
ITERS = 120  # the tiny preset's iterations: the fake runs below "finished" them


# --- set-ups: (tmp, request) -> None; RUN = tmp / "run" -------------------------------------------------------

def _fake_run(tmp: Path, name: str = "run", checkpoint: bool = True, finished: bool = False) -> Path:
    """A run dir as the tiny config leaves it: config.json (the CLI's own record), metrics, a (fake) step."""
    run = tmp / name
    run.mkdir(parents=True)
    write_config(run, run_record(cli.parse([*BASE, "--run-dir", str(run)])))
    (run / "metrics.jsonl").write_text(f'{{"iteration": {ITERS}}}\n')
    if checkpoint:
        (run / "checkpoints" / f"step_{ITERS}").mkdir(parents=True)
        (run / "checkpoints" / f"step_{ITERS}" / "meta.json").write_text("{}\n")
    if finished:
        (run / "summary.json").write_text(json.dumps({"iterations": ITERS, "state_digest": "x"}) + "\n")
    return run


def _existing(tmp, request):
    _fake_run(tmp)


def _finished(tmp, request):
    _fake_run(tmp, finished=True)


def _moved(tmp, request):
    """A finished run made at tmp/old, then moved to tmp/run."""
    os.rename(_fake_run(tmp, "old", finished=True), tmp / "run")


def _no_checkpoints(tmp, request):
    _fake_run(tmp, checkpoint=False)


def _garbage_config(tmp, request):
    (tmp / "run").mkdir()
    (tmp / "run" / "config.json").write_text("{not json")


def _list_config(tmp, request):
    (tmp / "run").mkdir()
    (tmp / "run" / "config.json").write_text("[1, 2]\n")


def _garbage_summary(tmp, request):
    (_fake_run(tmp) / "summary.json").write_text("{garbage")


def _npz_reward_map(tmp, request):
    np.savez(tmp / "x.npz", reward=np.zeros((5, 5)))


HOLDER = ("import fcntl, os, sys, time\n"
          "fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)\n"
          "fcntl.flock(fd, fcntl.LOCK_EX)\n"
          "os.write(fd, str(os.getpid()).encode())\n"
          "print('locked', flush=True)\n"
          "time.sleep(120)\n")


def _locked(tmp, request):
    """An existing run whose .lock another process holds (as a run in progress would)."""
    run = _fake_run(tmp)
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(run / ".lock")], stdout=subprocess.PIPE, text=True)
    request.addfinalizer(lambda: (proc.kill(), proc.wait()))
    assert proc.stdout.readline().strip() == "locked"


# --- patches: monkeypatch -> None ---------------------------------------------------------------------------------

def _at_build(effect):
    """Runs effect() when the run builds its algorithm: after config.json (and an extend's rewrite) and demos.npz
    were written, before anything is jitted."""
    def build(cfg, env):
        assert (Path(cfg.run_dir) / "config.json").exists()
        effect()
    return lambda monkeypatch: monkeypatch.setattr(runner_module, "Mairl", build)


def _raise(exc):
    def effect():
        raise exc
    return effect


def _sigterm():
    os.kill(os.getpid(), signal.SIGTERM)  # the handler raises at the next bytecode


def _small_device(monkeypatch):
    monkeypatch.setattr(memory, "device_bytes", lambda: (16 * 10**9, "test device"))


INTERRUPTED = _at_build(_raise(KeyboardInterrupt))


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    args: tuple[str, ...]  # "{tmp}" is replaced by the test's tmp_path
    code: int
    message: str  # a substring of the one line
    setup: typing.Callable | None = None
    patch: typing.Callable | None = None
    entry: str = "cli"  # or "sweep"
    stream: str = "err"  # where the one line goes
    stdout_has: str = ""  # also said on stdout (e.g. the extend line)

    def argv(self, tmp: Path) -> list[str]:
        args = [a.replace("{tmp}", str(tmp)) for a in self.args]
        if not any(a.startswith("--run-dir") for a in args):
            args += ["--run-dir", str(tmp / "run")]
        if self.entry == "sweep" and "--seeds" not in args:
            args = ["--seeds", "2", *args]
        return BASE + args


KEPT = "interrupted before training started; nothing written; the earlier checkpoints are kept"
CASES = [
    # a run dir is its identity, not its spelling
    Case("run-dir-trailing-slash", ("--run-dir", "{tmp}/run/"), 0, "already finished", _finished, stream="out"),
    Case("run-dir-dot", ("--run-dir", "{tmp}/run/./"), 0, "already finished", _finished, stream="out"),
    Case("run-dir-moved", (), 0, "already finished", _moved, stream="out"),
    Case("run-dir-spelled-differently-resumes", ("--run-dir", "{tmp}/./run"), 130, KEPT, _existing, INTERRUPTED),
    Case("run-dir-empty", ("--run-dir", ""), 2, "--run-dir '': must name a directory"),
    # no two processes on one run dir
    Case("run-dir-locked", (), 4, "in use by another run (pid ", _locked),
    # a failed or interrupted extend leaves the run as it was
    Case("extend-interrupted", ("--train.iterations", "140"), 130, KEPT, _existing, INTERRUPTED,
         stdout_has="train.iterations 120 -> 140 (continuing from its last checkpoint)"),
    Case("extend-out-of-memory", ("--train.iterations", "140"), 4, "out of device memory: RESOURCE_EXHAUSTED",
         _existing, _at_build(_raise(RuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 10 GB")))),
    Case("extend-sigterm", ("--train.iterations", "140"), 130, KEPT, _existing, _at_build(_sigterm)),
    Case("extend-crash", ("--train.iterations", "140"), 2, "error: boom", _existing, _at_build(_raise(ValueError("boom")))),
    Case("extend-without-checkpoints", ("--train.iterations", "140"), 130,
         "interrupted before training started; nothing written", _no_checkpoints, INTERRUPTED,
         stdout_has="holds no checkpoint (deleted?), so training starts again from iteration 0"),
    Case("sigterm-before-the-loop", (), 130, "interrupted before training started; nothing written",
         patch=_at_build(_sigterm)),
    # garbage in the run dir is one line
    Case("config-garbage", (), 2, "has an unreadable config.json", _garbage_config),
    Case("config-not-an-object", (), 2, "has an unreadable config.json (a JSON list", _list_config),
    Case("summary-garbage", (), 130, KEPT, _garbage_summary, INTERRUPTED),
    # combinations that would do nothing
    Case("backend-on-gridworld", ("--backend", "mjx"), 2, "--backend mjx: this env (gridworld) has no physics backend"),
    Case("backend-on-pointmass", ("--env", "pointmass", "--backend", "mjx"), 2,
         "--backend mjx: this env (pointmass) has no physics backend"),
    Case("bc-sim-gradient", ("--algo", "bc", "--train.gradient", "sim"), 2,
         "--train.gradient sim: only --algo mairl / mgail take a pathwise gradient; bc ignores it"),
    Case("gail-imagined-gradient", ("--algo", "gail", "--train.gradient", "imagined"), 2, "gail ignores it"),
    Case("cpu-preset-on-gridworld", ("--preset", "cpu"), 2, "--preset cpu: gridworld has only the paper and tiny"),
    Case("demo-steps-beyond-the-episode", ("--demo-steps", "1000000"), 2, "--demo-steps 1000000: must be <= 1000"),
    Case("demo-steps-on-pointmass", ("--env", "pointmass", "--demo-steps", "20"), 2,
         "--demo-steps 20: pointmass keeps its own episode length"),
    Case("reward-map-npz", ("--reward-map", "{tmp}/x.npz"), 2, "x.npz: must be a .npy file", _npz_reward_map),
    Case("sweep-seeds-too-many", ("--seeds", "10000"), 2, "--seeds 10000: at most 1024 seeds", entry="sweep"),
    # sizes that cannot fit: refused before anything is compiled (a 16 GB device)
    Case("num-envs-too-big", ("--train.num-envs", "10000000", "--train.buffer-size", "10000000"), 2,
         "--train.num-envs 10000000: the run needs at least", patch=_small_device),
    Case("eval-episodes-too-big", ("--train.eval-episodes", "1000000000"), 2,
         "--train.eval-episodes 1000000000: the run needs at least 40.0 GB", patch=_small_device),
    Case("sweep-seeds-times-sizes-too-big", ("--seeds", "1000", "--train.num-envs", "10000", "--train.buffer-size",
                                               "10000"), 2, "the run needs at least 55.5 GB for 1000 seeds",
         patch=_small_device, entry="sweep"),
    Case("buffer-too-big", ("--train.buffer-size", "4000000000"), 2, "--train.buffer-size 4000000000: the run needs",
         patch=_small_device),
]




@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_user_case_is_one_line_with_its_exit_code_and_leaves_the_run_as_it_was(case, tmp_path, capsys, monkeypatch,
                                                                                 request):
    monkeypatch.chdir(tmp_path)  # `--run-dir ""` would write here
    if case.setup is not None:
        case.setup(tmp_path, request)
    if case.patch is not None:
        case.patch(monkeypatch)
    jitted = []
    real_jit = jax.jit
    monkeypatch.setattr(jax, "jit", lambda *a, **k: jitted.append(a[:1]) or real_jit(*a, **k))
    before = tree(tmp_path)
    capsys.readouterr()
    try:
        code = (sweep.main if case.entry == "sweep" else cli.main)(case.argv(tmp_path))
    except SystemExit as exit_:
        code = exit_.code
    out = capsys.readouterr()
    assert "Traceback" not in out.err + out.out
    assert code == case.code, (out.out, out.err)
    shown = out.err if case.stream == "err" else out.out
    lines = [line for line in shown.splitlines() if line.strip()]
    assert len(lines) == 1, shown
    assert case.message in lines[0], lines[0]
    if case.stream == "out":
        assert out.err == ""
    assert case.stdout_has in out.out, out.out
    assert not jitted, f"jitted {jitted}: did it compile or train?"
    assert tree(tmp_path) == before  # nothing left behind; config.json as it was


def test_a_refused_second_run_leaves_the_first_ones_new_files_alone(tmp_path, capsys, monkeypatch, request):
    """The refused process must not roll back what the running one wrote after the refused one looked."""
    from mairl_jax.store import rundir

    _locked(tmp_path, request)
    run = tmp_path / "run"
    real_lock = rundir.lock

    def lock_after_the_holder_wrote(path):
        (run / "checkpoints" / "step_140").mkdir()  # the holder's next checkpoint, while we start
        return real_lock(path)

    monkeypatch.setattr(rundir, "lock", lock_after_the_holder_wrote)
    code = cli.main([*BASE, "--run-dir", str(run)])
    assert code == 4 and "in use by another run" in capsys.readouterr().err
    assert (run / "checkpoints" / "step_140").is_dir()


def test_lock_is_released_when_the_holder_is_killed(tmp_path):
    from mairl_jax.store import rundir

    run = _fake_run(tmp_path)
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(run / ".lock")], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    with pytest.raises(rundir.RunDirBusyError, match=f"pid {proc.pid}"):
        rundir.lock(run)
    proc.kill()  # SIGKILL: the OS drops the flock
    proc.wait()
    rundir.lock(run)
    rundir.release(run)


def test_full_disk_at_a_checkpoint_is_one_line_and_the_previous_step_stays(tmp_path, capsys, monkeypatch):
    """ENOSPC while saving step 20 of a 20-iteration run whose step 10 was saved: exit 4, one line, no traceback;
    step 10 is the resume point."""
    from mairl_jax.store.checkpoint import CheckpointStore

    real = CheckpointStore._write_staged

    def full_at_20(self, staging, step, *args):
        if step == 20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(staging / "state"))
        return real(self, staging, step, *args)

    monkeypatch.setattr(CheckpointStore, "_write_staged", full_at_20)
    run = tmp_path / "run"
    code = cli.main([*BASE, "--run-dir", str(run), "--train.iterations", "20", "--train.iters-per-chunk", "10",
                     "--train.eval-episodes", "20", "--train.checkpoint-every", "1"])
    out = capsys.readouterr()
    lines = [line for line in out.err.splitlines() if line.strip()]
    assert code == 4 and "Traceback" not in out.err, out.err
    assert len(lines) == 1 and "saving step 20" in lines[0] and "No space left on device" in lines[0], lines
    assert "step 10 stays the resume point" in lines[0], lines
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step_10"]
    assert not (run / "summary.json").exists()
