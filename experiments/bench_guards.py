"""The wall-clock budget of the pointmass learning guards (tests/test_continuous_learning.py), as a benchmark.

    python -m experiments.bench_guards [--cases mairl_sa,gail] [--budget-s 90] [--out FILE.json] [--root DIR]

Each case trains once through the CLI in this process (the `cpu` preset, 300 iterations = 240k env steps) and
prints its wall seconds (training loop incl. compile, summary.json's wall_s) next to the budget of the issue
(90 s on the 2-core CI machine) and its normalized returns. The tests assert the returns and the budget in
iterations / env steps only: a wall-clock time depends on the machine and on what else runs on it, so it is
measured here, on an idle machine, and never decides whether a test passes.
tests/test_continuous_learning.py runs this script in a subprocess (with --root, to read each run's summary.json)
at XLA's default optimisation level: 300 iterations are cheaper there than at the suite's fast-compile flags.
Exit code: 0 (the numbers are a report; `over_budget` in the JSON says which cases took longer).
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

CASES = {  # name: (flags, mean-action threshold, stochastic floor)
    "mairl_sa": (["--algo", "mairl", "--reward-input", "s,a"], 0.9, 0.7),
    "mairl_s": (["--algo", "mairl", "--reward-input", "s"], 0.9, 0.7),
    "airl_sa": (["--algo", "airl", "--reward-input", "s,a"], 0.8, 0.7),
    "gail": (["--algo", "gail"], 0.8, 0.5),
}
ITERATIONS = 300
BUDGET_S = 90.0  # the budget: training loop incl. compile, on the 2-core CI machine


def argv(name: str, run_dir: Path) -> list[str]:
    """The CLI arguments of a guard case (what the test runs too)."""
    return ["--env", "pointmass", "--preset", "cpu", *CASES[name][0], "--seed", "0", "--run-dir", str(run_dir),
            "--train.eval-episodes", "200", "--train.iters-per-chunk", "50", "--train.iterations", str(ITERATIONS)]


def run_case(name: str, root: Path) -> dict:
    """Trains one case; returns its wall seconds (summary's and the whole call's) and returns."""
    from mairl_jax import cli

    run_dir = root / name
    start = time.perf_counter()
    code = cli.main(argv(name, run_dir))
    total = time.perf_counter() - start
    if code != 0:
        return {"case": name, "exit_code": code}
    s = json.loads((run_dir / "summary.json").read_text())
    return {"case": name, "exit_code": 0, "wall_s": s["wall_s"], "call_wall_s": total,
            "normalized_return_mean_action": s["normalized_return_mean_action"],
            "normalized_return": s["normalized_return"], "iterations": s["iterations"], "env_steps": s["env_steps"]}


def main(args: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    p.add_argument("--budget-s", type=float, default=BUDGET_S)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    p.add_argument("--root", default=None, help="keep the run dirs here (<root>/<case>; default: a temporary dir)")
    a = p.parse_args(args)
    names = [n for n in a.cases.split(",") if n]
    unknown = [n for n in names if n not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.root or tmp)
        root.mkdir(parents=True, exist_ok=True)
        for name in names:
            r = run_case(name, root)
            results.append(r)
            wall = r.get("wall_s")
            shown = "failed" if wall is None else (f"{wall:.1f} s (budget {a.budget_s:.0f} s"
                                                   f"{', OVER' if wall > a.budget_s else ''})")
            print(f"{name}: {shown}", flush=True)
    record = {"budget_s": a.budget_s, "cases": results,
              "over_budget": [r["case"] for r in results if r.get("wall_s", float("inf")) > a.budget_s]}
    if a.out:
        Path(a.out).write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
