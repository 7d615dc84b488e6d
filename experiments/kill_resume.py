"""kill -9 at random moments, resume, compare: does every interrupted run end in the state of an uninterrupted one?

    python -m experiments.kill_resume [--trials 20] [--seed 0] [--cases gridworld-mairl,gridworld-bc,...]
        [--moments random,save,finalize] [--root DIR] [--out FILE.json] [--no-warm] [--args "CLI FLAGS"]

Cases (`--cases`, default all): GridWorld tiny and pointmass tiny, each with MAIRL and BC (the baseline), run
through `python -m mairl_jax.cli` in a subprocess of their own (a checkpoint every chunk). Per case one
uninterrupted reference run gives the summary's `state_digest` and the run's duration. Each trial (cases taken
in turn) starts the same command in a fresh run dir, sends SIGKILL at one moment, then runs the same command again
until it exits 0 (resumed from whatever the kill left: no checkpoint, a torn save, a half-written finalize), and
compares the summary's state_digest with the reference's (and that metrics.jsonl has each iteration once, up to
the last). The moments, in turn:

    random     uniformly within the reference run's duration (start-up, compile, training, finalize)
    save       the moment a checkpoint save is under way (a `.staging-*` dir exists in checkpoints/)
    finalize   after the last metrics row, while the final evaluation, plots and summary.json are written

Prints one line per trial and `k/N trials resumed to the reference state`; --out writes the trials as JSON.
`--args` appends CLI flags to every case's command (a later flag wins; tests/test_reliability.py runs the
GridWorld case with its own in-process runs' iterations, chunk and evaluation, whose programs are then in the
compilation cache). Exit code 0 when k == N, else 1. CPU only (JAX_PLATFORMS=cpu); the persistent compilation cache (ROOT/.jax_cache
unless JAX_COMPILATION_CACHE_DIR is set) makes every process after the first load its programs instead.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {
    "gridworld-mairl": ["--env", "gridworld", "--preset", "tiny", "--algo", "mairl", "--train.iterations", "40",
                        "--train.iters-per-chunk", "10", "--train.eval-episodes", "20"],
    "gridworld-bc": ["--env", "gridworld", "--preset", "tiny", "--algo", "bc", "--train.iterations", "40",
                     "--train.iters-per-chunk", "10", "--train.eval-episodes", "20"],
    "pointmass-mairl": ["--env", "pointmass", "--preset", "tiny", "--algo", "mairl", "--reward-input", "s,a",
                        "--train.iterations", "8", "--demo-episodes", "8"],
    "pointmass-bc": ["--env", "pointmass", "--preset", "tiny", "--algo", "bc", "--train.iterations", "8",
                     "--train.iters-per-chunk", "2", "--demo-episodes", "8"],
}
COMMON = ["--seed", "0", "--train.checkpoint-every", "1"]
MOMENTS = ("random", "save", "finalize")
REPO = Path(__file__).resolve().parent.parent
POLL_S = 0.002
EXTRA: list[str] = []  # --args, appended to every case's command


def _argv(case: str) -> list[str]:
    return [*CASES[case], *EXTRA]


def _total(case: str) -> int:
    """The case's --train.iterations (the last one given)."""
    argv = _argv(case)
    last = max(i for i, flag in enumerate(argv) if flag == "--train.iterations")
    return int(argv[last + 1])


def _env(cache: str) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    return env


def _start(case: str, run_dir: Path, env: dict, log: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "mairl_jax.cli", *CASES[case], *COMMON, *EXTRA, "--run-dir", str(run_dir)]
    out = open(log, "a")
    return subprocess.Popen(argv, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)


def _finish(case: str, run_dir: Path, env: dict, log: Path, tries: int = 3) -> int:
    """Runs the command until it exits 0 (at most `tries` times); returns the last exit code."""
    code = -1
    for _ in range(tries):
        code = _start(case, run_dir, env, log).wait()
        if code == 0:
            break
    return code


def _digest(run_dir: Path):
    try:
        return json.loads((run_dir / "summary.json").read_text())["state_digest"]
    except (OSError, ValueError, KeyError):
        return None


def _last_iteration(run_dir: Path) -> int:
    try:
        lines = (run_dir / "metrics.jsonl").read_text().splitlines()
        return json.loads(lines[-1])["iteration"] if lines else -1
    except (OSError, ValueError, KeyError, IndexError):
        return -1


def _rows_ok(run_dir: Path, total: int) -> bool:
    """metrics.jsonl after the resume: iterations strictly increasing (no row of the killed run duplicated or left
    past the checkpoint resumed from), the last one the run's last iteration."""
    try:
        its = [json.loads(line)["iteration"] for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    except (OSError, ValueError, KeyError):
        return False
    return bool(its) and all(a < b for a, b in zip(its, its[1:])) and its[-1] == total


def _saving(run_dir: Path) -> bool:
    try:
        return any(p.name.startswith(".staging-") for p in (run_dir / "checkpoints").iterdir())
    except OSError:
        return False


def _wait_for(proc: subprocess.Popen, ready, limit_s: float) -> bool:
    """Polls until ready() (True) or the process ends / limit_s passes (False)."""
    end = time.monotonic() + limit_s
    while proc.poll() is None and time.monotonic() < end:
        if ready():
            return True
        time.sleep(POLL_S)
    return False


def _kill_at(proc: subprocess.Popen, moment: str, run_dir: Path, case: str, duration: float, rng) -> dict:
    """Sends SIGKILL at the trial's moment; returns what happened."""
    t0 = time.monotonic()
    total = _total(case)
    if moment == "random":
        time.sleep(rng.uniform(0.05, 0.95) * duration)
        reached = True
    elif moment == "save":
        skip = rng.randrange(3)  # not always the first save
        reached = False
        for j in range(skip + 1):
            reached = _wait_for(proc, lambda: _saving(run_dir), 2 * duration)
            if not reached:
                break
            if j != skip:
                _wait_for(proc, lambda: not _saving(run_dir), 2 * duration)
        time.sleep(rng.uniform(0, 0.02))
    else:
        reached = _wait_for(proc, lambda: _last_iteration(run_dir) >= total, 2 * duration)
        time.sleep(rng.uniform(0, 1.0))
    alive = proc.poll() is None
    if alive:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return {"kill_at_s": round(time.monotonic() - t0, 3), "moment_reached": reached, "killed": alive,
            "saving_when_killed": _saving(run_dir)}


def reference(case: str, root: Path, env: dict, warm: bool = True) -> dict:
    """The uninterrupted run of a case: its state_digest and duration (with `warm`, after a first run that fills
    the compilation cache, so the duration is a trial's)."""
    if warm:
        _finish(case, root / f"warm_{case}", env, root / f"warm_{case}.log", tries=1)
    run_dir = root / f"ref_{case}"
    t0 = time.monotonic()
    code = _finish(case, run_dir, env, root / f"ref_{case}.log", tries=1)
    return {"case": case, "exit_code": code, "duration_s": time.monotonic() - t0, "state_digest": _digest(run_dir)}


def trial(i: int, case: str, moment: str, ref: dict, root: Path, env: dict, rng) -> dict:
    """One kill and resume; ok when the resumed run's state_digest is the reference's."""
    run_dir = root / f"trial_{i:03d}_{case}_{moment}"
    log = root / f"{run_dir.name}.log"
    kill = _kill_at(_start(case, run_dir, env, log), moment, run_dir, case, ref["duration_s"], rng)
    code = _finish(case, run_dir, env, log)
    digest = _digest(run_dir)
    leftovers = [p.name for p in (run_dir / "checkpoints").iterdir() if p.name.startswith((".staging-", ".trash-"))] \
        if (run_dir / "checkpoints").is_dir() else []
    rows_ok = _rows_ok(run_dir, _total(case))
    ok = code == 0 and digest is not None and digest == ref["state_digest"] and not leftovers and rows_ok
    resumed = "resumed from iteration" in log.read_text(errors="replace")
    return {"trial": i, "case": case, "moment": moment, **kill, "resume_exit_code": code, "digest_equal":
            digest == ref["state_digest"], "leftovers": leftovers, "rows_ok": rows_ok, "resumed": resumed, "ok": ok}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--moments", default=",".join(MOMENTS))
    p.add_argument("--root", default=None, help="where the run dirs go (default: a temporary dir, removed)")
    p.add_argument("--out", default=None)
    p.add_argument("--no-warm", action="store_true", help="no cache-filling run before each reference (the "
                   "compilation cache is already warm)")
    p.add_argument("--args", default="", help="CLI flags appended to every case's command (a later flag wins)")
    a = p.parse_args(argv)
    cases = [c for c in a.cases.split(",") if c]
    moments = [m for m in a.moments.split(",") if m]
    bad = [c for c in cases if c not in CASES] + [m for m in moments if m not in MOMENTS]
    if bad or a.trials < 1:
        p.error(f"unknown case / moment {', '.join(bad)}" if bad else "--trials must be >= 1")
    EXTRA[:] = a.args.split()
    rng = random.Random(a.seed)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.root or tmp)
        root.mkdir(parents=True, exist_ok=True)
        env = _env(str(root / ".jax_cache"))
        refs = {}
        for c in cases:
            refs[c] = reference(c, root, env, warm=not a.no_warm)
            print(f"reference {c}: exit {refs[c]['exit_code']}, {refs[c]['duration_s']:.1f} s, "
                  f"state_digest {str(refs[c]['state_digest'])[:16]}", flush=True)
        results = []
        for i in range(a.trials):
            case, moment = cases[i % len(cases)], moments[(i // len(cases)) % len(moments)]
            r = trial(i, case, moment, refs[case], root, env, rng)
            results.append(r)
            print(f"trial {i}: {case} kill at {moment} ({r['kill_at_s']} s, killed={r['killed']}, "
                  f"saving={r['saving_when_killed']}) -> resume exit {r['resume_exit_code']}, "
                  f"{'same state' if r['ok'] else 'DIFFERENT / FAILED'}", flush=True)
    k, killed = sum(r["ok"] for r in results), sum(r["killed"] for r in results)
    print(f"{k}/{len(results)} trials resumed to the reference state ({killed} killed while running, "
          f"{sum(r['saving_when_killed'] for r in results)} of them during a checkpoint save)", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({"ok": k, "trials": len(results), "killed": killed,
                                           "references": list(refs.values()), "results": results}, indent=2) + "\n")
    return 0 if k == len(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
