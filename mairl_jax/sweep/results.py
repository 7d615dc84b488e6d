"""A grid point's results: sweep.json (aggregates over the seeds' summary.json) and learning_curves.png."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

SWEEP_FORMAT = 1


def _numeric(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def aggregate(summaries: dict[int, dict]) -> dict[str, dict]:
    """{metric: {mean, std, min, max, n, values}} for every numeric summary field (the seed itself excluded).

    Statistics are over the finite values (std with ddof=0); `values` lists every seed in seed order, a
    non-finite value as None.
    """
    seeds = sorted(summaries)
    names = [k for k in dict.fromkeys(k for s in seeds for k in summaries[s])
             if k != "seed" and any(_numeric(summaries[s].get(k)) for s in seeds)]
    out = {}
    for name in names:
        vals = [summaries[s].get(name) for s in seeds]
        vals = [float(v) if _numeric(v) else None for v in vals]
        finite = np.asarray([v for v in vals if v is not None and math.isfinite(v)], np.float64)
        stats = ({"mean": float(finite.mean()), "std": float(finite.std()), "min": float(finite.min()),
                  "max": float(finite.max())} if finite.size else
                 {"mean": None, "std": None, "min": None, "max": None})
        out[name] = {**stats, "n": int(finite.size),
                     "values": [v if v is not None and math.isfinite(v) else None for v in vals]}
    return out


def write_point_results(point_dir: Path, record: dict, num_seeds: int, label: str) -> dict:
    """Reads seed_<k>/summary.json and metrics.jsonl of seeds 0..num_seeds-1, draws learning_curves.png (mean and
    min-max band of return_mean) and writes sweep.json = record + seeds, missing seeds, aggregates, digests."""
    from mairl_jax.run import plots
    from mairl_jax.run.logging import read_jsonl

    summaries, curves, missing = {}, {}, []
    for k in range(num_seeds):
        path = point_dir / f"seed_{k}" / "summary.json"
        if not path.exists():
            missing.append(k)
            continue
        summaries[k] = json.loads(path.read_text())
        rows = read_jsonl(path.parent / "metrics.jsonl")
        curves[k] = {int(r["iteration"]): r.get("return_mean", math.nan) for r in rows}
    xs = sorted(set().union(*curves.values())) if curves else []
    band = np.asarray([[curves[k].get(x, math.nan) for x in xs] for k in sorted(curves)], np.float64)
    plots.seed_band({label: band}, xs, point_dir / "learning_curves.png", ylabel="return_mean")
    result = {"format": SWEEP_FORMAT, **record, "missing_seeds": missing, "metrics": aggregate(summaries),
              "state_digests": {str(k): s.get("state_digest") for k, s in sorted(summaries.items())}}
    (point_dir / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
