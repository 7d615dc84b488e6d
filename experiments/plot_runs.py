"""Learning curves of finished run dirs: normalized return over env steps and over wall time, one figure.

    python -m experiments.plot_runs runs/halfcheetah-mairl-s0 runs/ant-mairl-s0 --out docs/results/cpu_curves.png

Normalized return = (R - R_random) / (R_expert - R_random) with the references in each run's summary.json; the
per-chunk curve is the stochastic policy's (`return_mean`) and, where the rows have it, the mean action's
(`return_mean_action`); the final mean-action score from summary.json is marked at the end of each curve.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mairl_jax.run.logging import read_jsonl  # noqa: E402


def load(run_dir: Path) -> tuple[dict, list[dict]]:
    """(summary, metrics rows) of a finished run dir."""
    return json.loads((run_dir / "summary.json").read_text()), read_jsonl(run_dir / "metrics.jsonl")


def plot(run_dirs: list[Path], out: Path) -> Path:
    """Two panels (env steps, wall minutes) with one line per run dir and curve kind; writes `out`."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    for run_dir in run_dirs:
        s, rows = load(run_dir)
        norm = lambda r: (r - s["random_return"]) / (s["expert_return"] - s["random_return"])
        label = f"{s['env']} {s['algo']}({s['reward_input']}) s{s['seed']}"
        for ax, x, scale in ((axes[0], "env_steps", 1e6), (axes[1], "wall_s", 60.0)):
            xs = [r[x] / scale for r in rows]
            line, = ax.plot(xs, [norm(r["return_mean"]) for r in rows], lw=1, label=f"{label} stochastic")
            if rows and "return_mean_action" in rows[0]:
                ax.plot(xs, [norm(r["return_mean_action"]) for r in rows], lw=1, ls="--", color=line.get_color(),
                        label=f"{label} mean action")
            end = s["env_steps"] / scale if x == "env_steps" else s["wall_s"] / scale
            ax.plot([end], [s["normalized_return_mean_action"]], "*", ms=10, color=line.get_color())
    for ax, xl in zip(axes, ("env steps (millions)", "wall clock (minutes, training loop incl. compile)")):
        ax.axhline(1.0, color="k", lw=0.5, ls=":")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel(xl)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("normalized return (star: final, mean action)")
    axes[0].legend(fontsize=7)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    print(plot(args.run_dirs, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
