"""MAIRL on the MJX envs over seeds, the time to normalized return 0.9, and the throughput ratio.

    python -m experiments.mujoco_results [--envs halfcheetah,ant] [--seeds 5] [--gradient model]
        [--reward-input s,a] [--runs-dir runs/mujoco] [--out docs/results/mujoco.json] [--no-bench] [-- cli flags]

Per env: one `python -m mairl_jax.sweep` (all seeds in one vmapped program) and, unless --no-bench, one
`python -m experiments.bench_throughput` at the same batch. The record (merged into --out by env, algo,
reward_input, gradient) holds normalized_return mean and std over seeds (stochastic policy and mean action,
100 test episodes per seed), minutes_to_0.9 and env_steps_to_0.9 (the first learning-curve evaluation at which
the seeds' mean normalized return reaches 0.9; wall clock from the sweep's start, compile included; null if
never), throughput_ratio (training over pure simulation env steps/s), the command, commit and card.
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from experiments.table1_gridworld import ROOT, device, git_commit
from mairl_jax.run.logging import read_jsonl
from mairl_jax.run.inputs import EXPERTS_DIR

RESULTS = ROOT / "docs" / "results"
TARGET = 0.9


def sweep_command(env: str, seeds: int, reward_input: str, gradient: str, run_dir: Path, extra: list[str]) -> list[str]:
    """The sweep subprocess of one env."""
    return [sys.executable, "-m", "mairl_jax.sweep", "--env", env, "--seeds", str(seeds), "--reward-input",
            reward_input, "--train.gradient", gradient, "--run-dir", str(run_dir), *extra]


def seed_curve(seed_rows: list[list[dict]], expert: float, random: float, key: str = "return_mean"):
    """[(wall minutes, env steps, mean normalized `key` over seeds)] at the evaluations every seed has.
    seed_rows: per seed, the metrics.jsonl rows (same iterations for every seed of a sweep)."""
    by_iter: dict[int, list[dict]] = {}
    for rows in seed_rows:
        for r in rows:
            if key in r:
                by_iter.setdefault(int(r["iteration"]), []).append(r)
    return [(float(max(r["wall_s"] for r in rows) / 60.0), int(rows[0]["env_steps"]),
             float(np.mean([(r[key] - random) / (expert - random) for r in rows])))
            for it, rows in sorted(by_iter.items()) if len(rows) == len(seed_rows)]


def time_to_target(seed_rows: list[list[dict]], expert: float, random: float, target: float = TARGET,
                   key: str = "return_mean"):
    """(minutes, env_steps) at the first evaluation whose mean normalized `key` over seeds >= target, else
    (None, None); wall clock from the run's start, compile included."""
    for minutes, steps, norm in seed_curve(seed_rows, expert, random, key):
        if norm >= target:
            return minutes, steps
    return None, None


def _stat(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def env_record(env: str, seeds: int, reward_input: str, gradient: str, point_dir: Path, cmd: list[str]) -> dict:
    """The mujoco.json record of one sweep (point_dir = the sweep's grid point directory). A sweep stopped before
    every seed's summary was written (its time limit ran out in the final evaluation) is recorded from its
    learning-curve evaluations, with the final statistics over the seeds that have a summary (`finalized_seeds`)."""
    seed_dirs = [point_dir / f"seed_{k}" for k in range(seeds)]
    summaries = [json.loads((d / "summary.json").read_text()) for d in seed_dirs if (d / "summary.json").exists()]
    rows = [read_jsonl(d / "metrics.jsonl") for d in seed_dirs]
    meta = json.loads((EXPERTS_DIR / f"{env}_meta.json").read_text())
    expert, random = (summaries[0]["expert_return"], summaries[0]["random_return"]) if summaries else (
        meta["expert_return"]["mean"], meta["random_return"]["mean"])
    minutes, steps = time_to_target(rows, expert, random)
    mean_minutes, mean_steps = time_to_target(rows, expert, random, key="return_mean_action")
    sweep_json = point_dir / "sweep.json"
    train_wall = (json.loads(sweep_json.read_text())["train_wall_s"] if sweep_json.exists()
                  else max(r["wall_s"] for seed_rows in rows for r in seed_rows))
    final = lambda key: _stat([s[key] for s in summaries]) if summaries else None
    return {
        "env": env, "algo": "mairl", "reward_input": reward_input, "gradient": gradient, "seeds": list(range(seeds)),
        "finalized_seeds": [s["seed"] for s in summaries],
        "normalized_return": final("normalized_return"),
        "normalized_return_mean_action": final("normalized_return_mean_action"),
        "return_mean": final("return_mean"), "return_mean_action": final("return_mean_action"),
        "expert_return": expert, "random_return": random,
        "per_seed_normalized_return": [s["normalized_return"] for s in summaries],
        "minutes_to_0.9": minutes, "env_steps_to_0.9": steps,
        "minutes_to_0.9_mean_action": mean_minutes, "env_steps_to_0.9_mean_action": mean_steps,
        "minutes_to_0.8": time_to_target(rows, expert, random, 0.8)[0],
        "curve": seed_curve(rows, expert, random), "curve_mean_action": seed_curve(rows, expert, random,
                                                                                   "return_mean_action"),
        "compile_s": summaries[0].get("compile_s") if summaries else None,
        "preset": json.loads((point_dir / "config.json").read_text()).get("config", {}).get("preset"),
        "train_wall_s": train_wall, "env_steps": max(r["env_steps"] for seed_rows in rows for r in seed_rows),
        "command": shlex.join(["python", *cmd[1:]]),
    }


def bench(env: str, gradient: str, extra: list[str]) -> dict | None:
    """bench_throughput's record for env at the sweep's batch, or None if it failed."""
    out = Path("/tmp") / f"bench_{env}_{gradient}.json"
    cmd = [sys.executable, "-m", "experiments.bench_throughput", "--env", env, "--train.gradient", gradient,
           "--out", str(out), *extra]
    proc = subprocess.run(cmd, cwd=ROOT)
    return json.loads(out.read_text()) if proc.returncode == 0 and out.exists() else None


def merge(out: Path, records: list[dict]) -> None:
    """Writes records into out, replacing earlier ones of the same env/algo/reward_input/gradient."""
    key = lambda r: (r["env"], r["algo"], r["reward_input"], r["gradient"], r.get("card"), r.get("preset"))
    old = json.loads(out.read_text())["records"] if out.exists() else []
    new_keys = {key(r) for r in records}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"records": [r for r in old if key(r) not in new_keys] + records}, indent=2) + "\n")


def markdown_row(r: dict) -> str:
    """One line of the RESULTS.md table."""
    fmt = lambda s: "n/a" if s is None else f"{s['mean']:.2f} ± {s['std']:.2f}"
    minutes = "not reached" if r["minutes_to_0.9"] is None else f"{r['minutes_to_0.9']:.1f}"
    ratio = "n/a" if r.get("throughput_ratio") is None else f"{r['throughput_ratio']:.2f}"
    return (f"| {r['env']} | mairl({r['reward_input']}) {r['gradient']} | {len(r['seeds'])} | {fmt(r['normalized_return'])} "
            f"| {fmt(r['normalized_return_mean_action'])} | {minutes} | {ratio} | {r['card']} |")


def wallclock_figure(records: list[dict], path: Path) -> Path:
    """Mean normalized return over seeds against wall minutes (compile included), sampled policy solid and mean
    action dashed, one colour per (env, card, preset); the 0.8 / 0.9 targets dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["env"] for r in records})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for i, r in enumerate(x for x in records if x["env"] == env and x.get("curve")):
            colour = f"C{i}"
            name = f"{r.get('card', '?')} {r.get('preset') or ''} ({len(r['seeds'])} seeds)"
            for key, style in (("curve", "-"), ("curve_mean_action", "--")):
                pts = r.get(key) or []
                if pts:
                    ax.plot([p[0] for p in pts], [p[2] for p in pts], style, color=colour, marker=".",
                            label=name + (" mean action" if style == "--" else " sampled"))
        for target in (0.8, 0.9):
            ax.axhline(target, color="grey", lw=0.7, ls=":")
        ax.set_title(env)
        ax.set_xlabel("wall minutes (compile included)")
        ax.set_ylabel("normalized return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def aggregate(dirs: list[str], card: str | None, commit: str | None) -> list[dict]:
    """Records of finished sweeps (each DIR is a sweep's --run-dir; its grid point `base`), e.g. runs made on
    the GPU machine and brought back; card / commit name where they ran (default: here)."""
    records = []
    for d in dirs:
        point = Path(d) / "base"
        cfg = json.loads((point / "config.json").read_text()).get("config", {})
        seeds = len(list(point.glob("seed_*")))
        cmd = ["python", "-m", "mairl_jax.sweep", "--env", cfg["env"], "--seeds", str(seeds), "--run-dir", d]
        rec = env_record(cfg["env"], seeds, cfg.get("reward_input", "s,a"), cfg.get("train", {}).get("gradient", "model"),
                         point, cmd)
        rec.update(card=card or device(), commit=commit or git_commit(), command=None)
        records.append(rec)
    return records


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="halfcheetah,ant")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--reward-input", default="s,a", choices=["s", "s,a"])
    p.add_argument("--gradient", default="model", choices=["model", "imagined", "sim"])
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "mujoco"))
    p.add_argument("--out", default=str(RESULTS / "mujoco.json"))
    p.add_argument("--no-bench", action="store_true", help="skip the throughput benchmark")
    p.add_argument("--aggregate", default=None, help="comma-separated finished sweep dirs: record them, run nothing")
    p.add_argument("--card", default=None, help="with --aggregate: the card the sweeps ran on")
    p.add_argument("--commit", default=None, help="with --aggregate: the commit they ran")
    p.add_argument("--figure", default=str(RESULTS / "mujoco_wallclock.png"))
    args, extra = p.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    if args.aggregate:
        records = aggregate([d for d in args.aggregate.split(",") if d], args.card, args.commit)
        for r in records:
            print(markdown_row(r), flush=True)
        merge(Path(args.out), records)
        wallclock_figure(json.loads(Path(args.out).read_text())["records"], Path(args.figure))
        return 0
    records, failed = [], []
    for env in [e for e in args.envs.split(",") if e]:
        run_dir = Path(args.runs_dir) / f"{env}-{args.gradient}-{args.reward_input.replace(',', '')}"
        cmd = sweep_command(env, args.seeds, args.reward_input, args.gradient, run_dir, extra)
        print("$", shlex.join(cmd), flush=True)
        if subprocess.run(cmd, cwd=ROOT).returncode != 0:
            failed.append(env)
            continue
        rec = env_record(env, args.seeds, args.reward_input, args.gradient, run_dir / "base", cmd)
        b = None if args.no_bench else bench(env, args.gradient, extra)
        rec.update(throughput_ratio=b and b["throughput_ratio"], sim_steps_per_s=b and b["sim_steps_per_s"],
                   train_steps_per_s=b and b["train_steps_per_s"], commit=git_commit(), card=device())
        records.append(rec)
        print(markdown_row(rec), flush=True)
    merge(Path(args.out), records)
    wallclock_figure(json.loads(Path(args.out).read_text())["records"], Path(args.figure))
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
