"""Regenerates the GridWorld MAIRL results: `python -m experiments.gridworld_results [--seeds 5]`.

Runs MAIRL(s) and MAIRL(s,a) on the shipped map and MAIRL(s) on a second map (experiments/maps/ring.npy)
through the CLI, then writes docs/results/gridworld.json (one record per group of runs) and the GridWorld
section of docs/RESULTS.md (between the gridworld markers).
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

from experiments.provenance import git_commit

ROOT = Path(__file__).resolve().parent.parent
MAPS = ROOT / "experiments" / "maps"
METRICS = ("normalized_return", "normalized_return_mean_action", "return_mean", "expert_return", "random_return",
           "reward_pearson", "reward_epic", "wall_s", "env_steps")


def second_map() -> Path:
    """A map with a ring of reward around a low centre, unlike the shipped two-corner map."""
    MAPS.mkdir(exist_ok=True)
    path = MAPS / "ring.npy"
    if not path.exists():
        yy, xx = np.mgrid[0:5, 0:5]
        ring = np.exp(-((np.hypot(yy - 2, xx - 2) - 2.0) ** 2)) * np.where(xx < 2, 1.0, 0.6)
        np.save(path, ring.astype(np.float32))
    return path


def run_group(reward_input: str, seeds: int, runs_root: Path, extra: list[str], tag: str) -> dict:
    summaries = []
    cmd0 = [sys.executable, "-m", "mairl_jax.cli", "--env", "gridworld", "--algo", "mairl", "--reward-input", reward_input, *extra]
    for seed in range(seeds):
        run_dir = runs_root / f"{tag}-s{seed}"
        cmd = [*cmd0, "--seed", str(seed), "--run-dir", str(run_dir)]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
        summaries.append(json.loads((run_dir / "summary.json").read_text()))
    rec = {"env": "gridworld", "algo": "mairl", "reward_input": reward_input, "group": tag, "seeds": seeds,
           "command": " ".join(["python", "-m", "mairl_jax.cli", *cmd0[3:], "--seed", "K"])}
    for k in METRICS:
        vals = np.array([s[k] for s in summaries], float)
        rec[k] = {"mean": float(vals.mean()), "std": float(vals.std()), "per_seed": vals.tolist()}
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--runs-root", default="runs/gridworld_results")
    args = ap.parse_args()
    commit = git_commit(short=True)
    device = f"CPU ({platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores)"
    root = Path(args.runs_root)
    groups = [("s", [], "default-s"), ("s,a", [], "default-sa"), ("s", ["--reward-map", str(second_map())], "ring-s")]
    records = []
    for reward_input, extra, tag in groups:
        rec = run_group(reward_input, args.seeds, root, extra, tag)
        rec.update(commit=commit, device=device)
        records.append(rec)
    out = ROOT / "docs" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "gridworld.json").write_text(json.dumps(records, indent=2) + "\n")
    write_markdown(records, commit, device)


def write_markdown(records: list[dict], commit: str, device: str) -> None:
    f = lambda r, k: f"{r[k]['mean']:.3f} ± {r[k]['std']:.3f}"
    lines = [f"Regenerate: `python -m experiments.gridworld_results --seeds {records[0]['seeds']}` "
             f"(commit {commit}, {device}; one record per group in docs/results/gridworld.json).", "",
             "| map | MAIRL | seeds | normalized return | (mean action) | return | expert / random | reward Pearson | reward EPIC | wall s / run |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        lines.append(f"| {r['group'].split('-')[0]} | ({r['reward_input']}) | {r['seeds']} | {f(r, 'normalized_return')} | "
                     f"{f(r, 'normalized_return_mean_action')} | {f(r, 'return_mean')} | {r['expert_return']['mean']:.2f} / "
                     f"{r['random_return']['mean']:.2f} | {f(r, 'reward_pearson')} | {f(r, 'reward_epic')} | {r['wall_s']['mean']:.0f} |")
    path = ROOT / "docs" / "RESULTS.md"
    text = path.read_text() if path.exists() else "# Results\n\n<!-- gridworld:start -->\n<!-- gridworld:end -->\n"
    start, end = "<!-- gridworld:start -->", "<!-- gridworld:end -->"
    head, rest = text.split(start)
    _, tail = rest.split(end)
    path.write_text(head + start + "\n" + "\n".join(lines) + "\n" + end + tail)


if __name__ == "__main__":
    main()
