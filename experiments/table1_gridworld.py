"""Table 1 (GridWorld): every method over several seeds, through the CLI.

    python -m experiments.table1_gridworld [--seeds 5] [--jobs 1] [--reuse] [--quick] [--only airl,gail] [--runs-dir runs/table1]

Each (method, seed) is one `python -m mairl_jax.cli --env gridworld --algo A --reward-input R --seed S
--run-dir DIR --force-new` process (`--quick` adds `--preset tiny`); its summary.json is read back. Writes
docs/results/table1.json (one record per method: mean and std over seeds of normalized_return, return_mean,
reward_pearson, reward_epic, wall_s, env_steps; per-seed values; the command; the commit; the device) and
docs/results/table1.md (the markdown table, also printed).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from experiments.tables import RESULTS, ROOT, device, git_commit  # noqa: F401  (ROOT, RESULTS: others import them here)
from experiments.tables import fmt as _fmt
# (algo as used by --algo, reward_input)
METHODS = (
    ("mairl", "s"), ("mairl", "s,a"), ("airl", "s"), ("airl", "s,a"), ("gail", "s"), ("gan_gcl", "s"),
    ("mgail", "s"), ("bc", "s"), ("maxent_irl", "s"), ("lp_irl", "s"),
)
# Methods whose reward_input does not change anything: the label omits it.
_NO_REWARD_INPUT = {"gail", "mgail", "bc", "gan_gcl", "maxent_irl", "lp_irl"}
STATS = ("normalized_return", "normalized_return_mean_action", "return_mean", "reward_pearson", "reward_epic",
         "wall_s", "env_steps")


def label(algo: str, reward_input: str) -> str:
    return algo if algo in _NO_REWARD_INPUT else f"{algo}({reward_input})"


def command(algo: str, reward_input: str, seed, run_dir, quick: bool, reuse: bool = False) -> list[str]:
    """The CLI command of one (method, seed); reuse: without --force-new, so a finished run is read back and an
    interrupted one resumes (the CLI's config guard refuses a run dir made with other settings)."""
    cmd = [sys.executable, "-m", "mairl_jax.cli", "--env", "gridworld", "--algo", algo, "--reward-input",
           reward_input, "--seed", str(seed), "--run-dir", str(run_dir), *([] if reuse else ["--force-new"])]
    return cmd + (["--preset", "tiny"] if quick else [])


def aggregate(algo: str, reward_input: str, summaries: list[dict], seeds: list[int], cmd_template: str) -> dict:
    """One table record from the per-seed summaries (keys a method lacks are None)."""
    rec = {"method": label(algo, reward_input), "algo": algo, "reward_input": reward_input, "seeds": seeds}
    for key in STATS:
        vals = [s[key] for s in summaries if s.get(key) is not None]
        ok = len(vals) == len(summaries) and vals
        rec[key] = {"mean": float(np.mean(vals)), "std": float(np.std(vals))} if ok else None
    rec["per_seed"] = {key: [s.get(key) for s in summaries] for key in ("normalized_return", "reward_pearson",
                                                                          "reward_epic", "state_digest")}
    rec["command"] = cmd_template
    return rec


def markdown(records: list[dict], meta: dict) -> str:
    lines = [f"GridWorld (5x5, default map), seeds {meta['seeds']}, commit {meta['commit'][:10]}, {meta['device']}"
             + (" — QUICK smoke run (--preset tiny)" if meta["quick"] else ""), "",
             "| method | normalized return | normalized return (mean action) | return | reward Pearson | reward EPIC "
             "| wall s | env steps |", "|---|---|---|---|---|---|---|---|"]
    for r in records:
        steps = "n/a" if r["env_steps"] is None else f"{r['env_steps']['mean']:.0f}"
        lines.append(f"| {r['method']} | {_fmt(r['normalized_return'])} | {_fmt(r['normalized_return_mean_action'])} "
                     f"| {_fmt(r['return_mean'])} | {_fmt(r['reward_pearson'])} | {_fmt(r['reward_epic'])} "
                     f"| {_fmt(r['wall_s'], 0)} | {steps} |")
    return "\n".join(lines) + "\n"


def learning_curves(methods, seeds, runs_dir: Path, path: Path) -> Path:
    """Normalized evaluation return over the fraction of training, mean and min-max band over seeds."""
    from mairl_jax.run.logging import read_jsonl
    from mairl_jax.run.plots import seed_band

    xs = np.linspace(0.0, 1.0, 21)
    curves = {}
    for algo, ri in methods:
        per_seed = []
        for seed in seeds:
            run_dir = runs_dir / f"{algo}-{ri.replace(',', '')}-s{seed}"
            rows = [r for r in read_jsonl(run_dir / "metrics.jsonl") if "return_mean" in r]
            if not rows or not (run_dir / "summary.json").exists():
                continue
            s = json.loads((run_dir / "summary.json").read_text())
            it = np.array([r["iteration"] for r in rows], float)
            norm = (np.array([r["return_mean"] for r in rows]) - s["random_return"]) / (s["expert_return"] - s["random_return"])
            per_seed.append(np.interp(xs, it / it[-1], norm))
        if per_seed:
            curves[label(algo, ri)] = np.stack(per_seed)
    return Path(seed_band(curves, xs, path, ylabel="normalized return (x: fraction of training)"))


def run_point(algo: str, reward_input: str, seed: int, runs_dir: Path, quick: bool, reuse: bool, env: dict) -> dict:
    """Train one (method, seed) through the CLI; its summary.json. Exits on a failed run."""
    run_dir = runs_dir / f"{algo}-{reward_input.replace(',', '')}-s{seed}"
    cmd = command(algo, reward_input, seed, run_dir, quick, reuse)
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"failed ({proc.returncode}): {shlex.join(cmd)}")
    summary = json.loads((run_dir / "summary.json").read_text())
    print(f"{label(algo, reward_input)} seed {seed}: normalized_return={summary['normalized_return']:.3f} "
          f"pearson={summary.get('reward_pearson', 'n/a')} ({time.time() - t0:.0f} s)", flush=True)
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per method")
    p.add_argument("--quick", action="store_true", help="smoke run: --preset tiny")
    p.add_argument("--only", default="", help="comma-separated algos (default: all)")
    p.add_argument("--reuse", action="store_true",
                   help="keep finished runs in --runs-dir and resume interrupted ones (default: retrain all)")
    p.add_argument("--jobs", type=int, default=1, help="CLI processes at once (each uses about one core)")
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "table1"))
    p.add_argument("--out", default=str(RESULTS / "table1.json"))
    p.add_argument("--plot-only", action="store_true", help="only redraw the learning-curve figure from --runs-dir")
    args = p.parse_args(argv)
    only = {a for a in args.only.split(",") if a}
    methods = [m for m in METHODS if not only or m[0] in only]
    seeds = list(range(args.seeds))
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    curves_png = Path(args.out).with_name("table1_curves.png")
    if args.plot_only:
        print(learning_curves(methods, seeds, Path(args.runs_dir), curves_png))
        return 0
    points = [(algo, ri, seed) for algo, ri in methods for seed in seeds]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:  # threads only wait on CLI processes
        summaries = dict(zip(points, pool.map(lambda pt: run_point(*pt, Path(args.runs_dir), args.quick, args.reuse, env),
                                              points)))
    records = []
    for algo, ri in methods:
        template_dir = Path(args.runs_dir) / f"{algo}-{ri.replace(',', '')}-s{{seed}}"
        template = shlex.join(["python", *command(algo, ri, "{seed}", template_dir, args.quick)[1:]])
        records.append(aggregate(algo, ri, [summaries[(algo, ri, s)] for s in seeds], seeds, template))
    meta = {"env": "gridworld", "seeds": seeds, "quick": args.quick, "commit": git_commit(), "device": device()}
    for r in records:
        r.update(commit=meta["commit"], device=meta["device"])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**meta, "records": records}, indent=2) + "\n")
    learning_curves(methods, seeds, Path(args.runs_dir), curves_png)
    table = markdown(records, meta)
    out.with_suffix(".md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
