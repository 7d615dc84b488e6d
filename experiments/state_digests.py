"""The state digests of tiny runs of every algorithm, to show that a refactoring changed no result bit.

    python -m experiments.state_digests [--repo DIR] [--out FILE.json] [--compare FILE.json] [--cases a,b]

Each case is one CLI run (`python -m mairl_jax.cli ... --preset tiny`, seed 0) in the checkout --repo (default:
this one; an older checkout, e.g. `git worktree add /tmp/old REV`, gives the reference), in a subprocess with the
same environment; the record is {case: summary.json's state_digest} plus the demonstrations' digests. With
--compare, the exit code is 1 if any case's digest differs from FILE's (cases missing on either side are listed).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from experiments.provenance import device

ROOT = Path(__file__).resolve().parent.parent
CASES = {
    "gridworld-mairl-s": ["--env", "gridworld", "--algo", "mairl", "--reward-input", "s"],
    "gridworld-airl-sa": ["--env", "gridworld", "--algo", "airl", "--reward-input", "s,a"],
    "gridworld-gail": ["--env", "gridworld", "--algo", "gail"],
    "gridworld-gan_gcl": ["--env", "gridworld", "--algo", "gan_gcl"],
    "gridworld-mgail": ["--env", "gridworld", "--algo", "mgail"],
    "gridworld-bc": ["--env", "gridworld", "--algo", "bc"],
    "pointmass-mairl-sa": ["--env", "pointmass", "--algo", "mairl", "--reward-input", "s,a"],
    "pointmass-airl-sa": ["--env", "pointmass", "--algo", "airl", "--reward-input", "s,a"],
    "halfcheetah-mairl-sa": ["--env", "halfcheetah", "--algo", "mairl", "--reward-input", "s,a"],
}


def run_case(repo: Path, name: str, root: Path) -> str | None:
    """The case's state_digest, or None if the run failed (its stderr tail is printed)."""
    run_dir = root / name
    cmd = [sys.executable, "-m", "mairl_jax.cli", *CASES[name], "--preset", "tiny", "--seed", "0",
           "--run-dir", str(run_dir)]
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(repo))
    proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        print(f"{name}: exit {proc.returncode}\n{proc.stderr[-1500:]}", file=sys.stderr)
        return None
    return json.loads((run_dir / "summary.json").read_text())["state_digest"]


def checkout_commit(repo: Path) -> str:
    """The short commit of a checkout, `+changes` when its tracked files differ from it."""
    git = lambda *args: subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True).stdout.strip()
    return (git("rev-parse", "--short", "HEAD") or "unknown") + ("+changes" if git("status", "--porcelain", "-uno")
                                                                 else "")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repo", default=str(ROOT), help="the checkout whose code runs (default: this one)")
    p.add_argument("--out", default=None, help="write {case: state_digest} here")
    p.add_argument("--compare", default=None, help="a record of an earlier --out: exit 1 on any difference")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    a = p.parse_args(argv)
    names = [n for n in a.cases.split(",") if n]
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    digests = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            digests[name] = run_case(Path(a.repo).resolve(), name, Path(tmp))
            print(f"{name}: {digests[name]}", flush=True)
    record = {"commit": checkout_commit(Path(a.repo)), "device": device(), "command": "python -m "
              "experiments.state_digests " + " ".join(argv if argv is not None else sys.argv[1:]), "digests": digests}
    code = 0 if all(digests.values()) else 1
    if a.compare:
        ref = json.loads(Path(a.compare).read_text())
        differ = [n for n in names if n in ref["digests"] and ref["digests"][n] != digests[n]]
        missing = sorted(set(names) ^ set(ref["digests"]))
        record["compared_with"] = {"commit": ref.get("commit"), "equal": [n for n in names if n not in differ and n
                                                                          in ref["digests"]], "differ": differ}
        print(f"{len(names) - len(differ)} / {len(names)} digests equal to {a.compare} ({ref.get('commit')})"
              + (f"; differ: {', '.join(differ)}" if differ else "") + (f"; only one side: {missing}" if missing else ""))
        code = 1 if differ else code
    if a.out:
        Path(a.out).write_text(json.dumps(record, indent=1) + "\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
