"""Table 2 (MuJoCo: brax halfcheetah, ant): every method over several seeds, through the CLI.

    python -m experiments.table2_mujoco [--envs halfcheetah,ant] [--seeds 5] [--only mairl,gail] [--quick]
        [--iterations N] [--runs-dir runs/table2] [--out docs/results/table2.json] [--plot-only] [--dry-run]
        [-- EXTRA CLI FLAGS]

Each (env, method, seed) is one `python -m mairl_jax.cli --env ENV --algo A --reward-input R --seed S
--run-dir RUNS/ENV/A-R-sS --force-new` process (`--quick` adds `--preset tiny`, `--iterations N` adds
`--train.iterations N`, flags after `--` are appended); its summary.json is read back. A failed run is
recorded (return code, last stderr lines) under its method's `failed` and the others go on; the exit code is
1 if any run failed. The demonstrations are experiments/experts/ENV.npz unless `-- --demos FILE` is given.

Writes docs/results/table2.json (one record per (env, method): mean and std over the seeds that finished of
normalized_return, normalized_return_mean_action, return_mean, return_mean_action, wall_s, env_steps; per-seed
values; the command; the commit; the device; plus one `expert` record per env from
experiments/experts/ENV_meta.json, n/a if missing), docs/results/table2.md (one markdown table per env, also
printed) and table2_curves_ENV.png next to the json (normalized evaluation return over env steps, mean and
min-max band over seeds). The paper's Table II reports the return of the mean action: both are kept.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from experiments import table1_gridworld as t1
from experiments.table1_gridworld import RESULTS, ROOT, _fmt, device, git_commit, label

ENVS = ("halfcheetah", "ant")
# (algo as used by --algo, reward_input); the tabular methods (maxent_irl, lp_irl) are GridWorld-only.
METHODS = (
    ("mairl", "s,a"), ("mairl", "s"), ("airl", "s,a"), ("airl", "s"), ("gail", "s"), ("gan_gcl", "s"),
    ("mgail", "s"), ("bc", "s"),
)
STATS = ("normalized_return", "normalized_return_mean_action", "return_mean", "return_mean_action", "wall_s",
         "env_steps")
EXPERTS = ROOT / "experiments" / "experts"
COLUMNS = ("return_mean", "return_mean_action", "normalized_return", "normalized_return_mean_action", "wall_s",
           "env_steps")
DIGITS = {"return_mean": 1, "return_mean_action": 1, "wall_s": 0, "env_steps": 0}


def _rel(path) -> str:
    """path relative to the repository root where it lies inside it, else as given."""
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def run_dir(runs_dir, env: str, algo: str, reward_input: str, seed) -> Path:
    """The run directory of one (env, method, seed): RUNS/ENV/ALGO-RI-sSEED (RI without its comma)."""
    return Path(runs_dir) / env / f"{algo}-{reward_input.replace(',', '')}-s{seed}"


def command(env: str, algo: str, reward_input: str, seed, rdir, quick: bool, iterations=None, extra=()) -> list[str]:
    """The CLI command of one run: table1's command with ENV, then --train.iterations N and the extra flags."""
    cmd = t1.command(algo, reward_input, seed, rdir, quick)
    cmd[cmd.index("--env") + 1] = env
    if iterations is not None:
        cmd += ["--train.iterations", str(iterations)]
    return cmd + list(extra)


def template(env: str, algo: str, reward_input: str, args) -> str:
    """The command of a (env, method) with `{seed}` in place of the seed, as stored in the records."""
    rdir = _rel(run_dir(args.runs_dir, env, algo, reward_input, "{seed}"))
    cmd = command(env, algo, reward_input, "{seed}", rdir, args.quick, args.iterations, args.extra)
    return shlex.join(["python", *cmd[1:]])


def plan(args) -> list[tuple]:
    """Every run of the table in order: (env, algo, reward_input, seed, run_dir, command)."""
    jobs = []
    for env in args.envs:
        for algo, ri in args.methods:
            for seed in args.seed_list:
                rdir = run_dir(args.runs_dir, env, algo, ri, seed)
                jobs.append((env, algo, ri, seed, rdir,
                             command(env, algo, ri, seed, rdir, args.quick, args.iterations, args.extra)))
    return jobs


def _child_env() -> dict:
    """The environment of a run: ours, with the repository on PYTHONPATH."""
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def run_one(cmd: list[str], rdir: Path, tail: int = 10) -> tuple[dict | None, dict | None, float]:
    """Runs one CLI process. Returns (summary, None, seconds), or (None, failure, seconds) where failure holds
    the return code and the last `tail` stderr lines (a run that exits 0 without a summary.json also fails)."""
    (rdir / "summary.json").unlink(missing_ok=True)  # never read a previous run's summary back
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=ROOT, env=_child_env(), capture_output=True, text=True)
    secs = time.time() - t0
    try:
        if proc.returncode == 0:
            return json.loads((rdir / "summary.json").read_text()), None, secs
    except (OSError, ValueError) as err:
        proc.stderr += f"\n(table2) no readable summary.json in {rdir}: {err}"
    lines = (proc.stderr.strip() or proc.stdout.strip()).splitlines()
    return None, {"returncode": proc.returncode, "stderr_tail": lines[-tail:], "process_s": secs}, secs


def progress_line(env: str, method: str, seed, summary: dict | None, failure: dict | None, secs: float) -> str:
    """One line per finished run: method, seed, normalized_return (or the failure), wall seconds."""
    if failure is not None:
        last = failure["stderr_tail"][-1] if failure["stderr_tail"] else ""
        return f"{env} {method} seed {seed}: FAILED (exit {failure['returncode']}) {last} ({secs:.0f} s)"
    return f"{env} {method} seed {seed}: normalized_return={summary['normalized_return']:.3f} ({secs:.0f} s)"


def _stat(summaries: list[dict], key: str):
    """{mean, std} of summaries[*][key]; None if there are none or one lacks the key."""
    vals = [s[key] for s in summaries if s.get(key) is not None]
    if not vals or len(vals) != len(summaries):
        return None
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals))}


def aggregate(env: str, algo: str, reward_input: str, summaries: list[dict], seeds: list, cmd_template: str,
              failed=()) -> dict:
    """One table record from the summaries of the seeds that finished (`seeds`); `failed` lists the others
    ({seed, returncode, stderr_tail, ...}). table1's record with the GridWorld reward metrics dropped."""
    base = t1.aggregate(algo, reward_input, summaries, list(seeds), cmd_template)
    return {"env": env, **{k: base[k] for k in ("method", "algo", "reward_input", "seeds")},
            **{key: _stat(summaries, key) for key in STATS},
            "per_seed": {key: [s.get(key) for s in summaries] for key in (*STATS, "process_s", "state_digest")},
            "failed": list(failed), "command": base["command"]}


def expert_record(env: str, experts_dir=EXPERTS) -> dict:
    """The `expert` row of an env from ENV_meta.json (the deterministic PPO expert over its demo episodes, so
    its values go in the mean-action columns); every value None (n/a) if the file is missing."""
    path = Path(experts_dir) / f"{env}_meta.json"
    rec = {"env": env, "method": "expert", "algo": "expert", "reward_input": None, **dict.fromkeys(STATS),
           "random_return": None, "source": _rel(path)}
    if not path.exists():
        return {**rec, "source": None, "note": f"n/a: {_rel(path)} missing"}
    meta = json.loads(path.read_text())
    exp, rnd = meta["expert_return"], meta["random_return"]
    span = exp["mean"] - rnd["mean"]
    rec.update(return_mean_action={"mean": float(exp["mean"]), "std": float(exp["std"])},
               random_return={"mean": float(rnd["mean"]), "std": float(rnd["std"])})
    if span:
        rec["normalized_return_mean_action"] = {"mean": 1.0, "std": float(exp["std"]) / abs(span)}
    return rec


def _cell(rec: dict, key: str) -> str:
    """One markdown cell: mean ± std (env steps: the mean only), n/a where missing."""
    if key == "env_steps":
        return "n/a" if rec[key] is None else f"{rec[key]['mean']:.0f}"
    return _fmt(rec[key], DIGITS.get(key, 2))


def _row(rec: dict) -> str:
    """One markdown row; a method with failed seeds says how many of its seeds finished."""
    name = rec["method"]
    if rec.get("failed"):
        name += f" ({len(rec['seeds'])}/{len(rec['seeds']) + len(rec['failed'])} seeds)"
    return "| " + " | ".join([name, *(_cell(rec, k) for k in COLUMNS)]) + " |"


def _notes(records: list[dict]) -> list[str]:
    """The lines under a table: where the expert row comes from, and every failed run."""
    lines = []
    for r in records:
        if r["method"] == "expert":
            lines.append(f"- expert: {r['note']}" if r.get("note") else
                         f"- expert: the PPO expert's mean-action return over its demonstrations ({r['source']}); "
                         f"random policy {_fmt(r['random_return'], 1)}")
        for f in r.get("failed", []):
            last = f["stderr_tail"][-1] if f["stderr_tail"] else ""
            lines.append(f"- FAILED: {r['method']} seed {f['seed']} (exit {f['returncode']}): {last}")
    return lines


def env_table(env: str, records: list[dict], meta: dict) -> str:
    """The markdown table of one env (its records, expert row included), with its header and notes."""
    head = (f"{env} (brax mjx), seeds {meta['seeds']}, commit {meta['commit'][:10]}, {meta['device']}"
            + (" — QUICK smoke run (--preset tiny)" if meta["quick"] else ""))
    lines = [head, "", "| method | return | return (mean action) | normalized return | normalized return (mean action) "
             "| wall s | env steps |", "|---|---|---|---|---|---|---|", *(_row(r) for r in records)]
    notes = _notes(records)
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"


def markdown(records: list[dict], meta: dict) -> str:
    """One markdown table per env of meta['envs'], in that order."""
    return "\n".join(env_table(env, [r for r in records if r["env"] == env], meta) for env in meta["envs"])


def _curve(rdir: Path):
    """(env_steps [n], normalized eval return [n], final normalized_return of summary.json) of a finished run;
    None if it has no evaluation rows or no summary."""
    from mairl_jax.logging import read_jsonl

    rows = [r for r in read_jsonl(rdir / "metrics.jsonl") if "return_mean" in r]
    if not rows or not (rdir / "summary.json").exists():
        return None
    s = json.loads((rdir / "summary.json").read_text())
    norm = (np.array([r["return_mean"] for r in rows]) - s["random_return"]) / (s["expert_return"] - s["random_return"])
    return np.array([r.get("env_steps", 0) for r in rows], float), norm, s["normalized_return"]


def learning_curves(env: str, methods, seeds, runs_dir, path, points: int = 41) -> Path:
    """Normalized evaluation return over env steps per method, mean and min-max band over seeds. A method
    without env interaction (BC: env_steps stays 0) is drawn flat at its final evaluation (summary.json)."""
    from mairl_jax.plots import seed_band

    runs = {label(a, ri): [c for seed in seeds if (c := _curve(run_dir(runs_dir, env, a, ri, seed))) is not None]
            for a, ri in methods}
    top = max([c[0].max() for cs in runs.values() for c in cs] + [0.0]) or 1.0
    xs = np.linspace(0.0, top, points)
    curves = {}
    for name, cs in runs.items():
        if cs and max(c[0].max() for c in cs) > 0:
            curves[name] = np.stack([np.interp(xs, st, nr, left=np.nan, right=np.nan) for st, nr, _ in cs])
        elif cs:
            curves[f"{name} (no env steps: final)"] = np.stack([np.full(points, final) for *_, final in cs])
    return Path(seed_band(curves, xs, path, ylabel=f"{env}: normalized return (x: env steps, 0..{top:.3g})"))


def curves_path(out, env: str) -> Path:
    """table2_curves_ENV.png next to the json."""
    return Path(out).with_name(f"table2_curves_{env}.png")


def parse_args(argv=None) -> argparse.Namespace:
    """The options; everything after a bare `--` is kept as extra CLI flags (args.extra)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cut = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated envs (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per method")
    p.add_argument("--only", default="", help="comma-separated algos (default: all)")
    p.add_argument("--quick", action="store_true", help="smoke run: --preset tiny")
    p.add_argument("--iterations", type=int, default=None, help="--train.iterations N for every run")
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "table2"))
    p.add_argument("--out", default=str(RESULTS / "table2.json"))
    p.add_argument("--plot-only", action="store_true", help="only redraw the learning-curve figures from --runs-dir")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    args = p.parse_args(argv[:cut])
    args.extra = argv[cut + 1:]
    args.envs = [e for e in args.envs.split(",") if e]
    only = {a for a in args.only.split(",") if a}
    if set(args.envs) - set(ENVS) or not args.envs:
        p.error(f"--envs: choose from {', '.join(ENVS)}")
    if only - {a for a, _ in METHODS}:
        p.error(f"--only: unknown {', '.join(sorted(only - {a for a, _ in METHODS}))}")
    args.methods = [m for m in METHODS if not only or m[0] in only]
    args.seed_list = list(range(args.seeds))
    args.runs_dir = Path(args.runs_dir).resolve()
    return args


def run_all(args) -> list[dict]:
    """Runs the plan, printing a line per run; one record per (env, method) plus each env's expert record."""
    jobs, records = plan(args), []
    for env in args.envs:
        records.append(expert_record(env))
        for algo, ri in args.methods:
            summaries, seeds, failed = [], [], []
            for _, _, _, seed, rdir, cmd in [j for j in jobs if j[:3] == (env, algo, ri)]:
                summary, failure, secs = run_one(cmd, rdir)
                print(progress_line(env, label(algo, ri), seed, summary, failure, secs), flush=True)
                if failure is None:
                    summaries.append({**summary, "process_s": secs})
                    seeds.append(seed)
                else:
                    failed.append({"seed": seed, **failure})
            records.append(aggregate(env, algo, ri, summaries, seeds, template(env, algo, ri, args), failed))
    return records


def write_outputs(records: list[dict], args) -> str:
    """Writes the json, the markdown and the figures; returns the markdown."""
    meta = {"envs": args.envs, "seeds": args.seed_list, "quick": args.quick, "commit": git_commit(),
            "device": device()}
    for r in records:
        r.update(commit=meta["commit"], device=meta["device"])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**meta, "records": records}, indent=2) + "\n")
    for env in args.envs:
        learning_curves(env, args.methods, args.seed_list, args.runs_dir, curves_path(out, env))
    table = markdown(records, meta)
    out.with_suffix(".md").write_text(table)
    return table


def main(argv=None) -> int:
    """Entry point; returns 0, or 1 if any run failed."""
    args = parse_args(argv)
    if args.dry_run:
        print("\n".join(shlex.join(job[-1]) for job in plan(args)))
        return 0
    if args.plot_only:
        for env in args.envs:
            print(learning_curves(env, args.methods, args.seed_list, args.runs_dir, curves_path(args.out, env)))
        return 0
    records = run_all(args)
    print(write_outputs(records, args))
    n_failed = sum(len(r.get("failed", [])) for r in records)
    if n_failed:
        print(f"{n_failed} run(s) failed: see `failed` in {args.out}", file=sys.stderr)
    return 1 if n_failed else 0


if __name__ == "__main__":
    sys.exit(main())
