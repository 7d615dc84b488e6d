"""Table 3 (UR5 reaching and grasping, envs/ur5*.py): every method over seeds, through the CLI.

    python -m experiments.table3_ur5 [--envs ur5_reach,ur5_grasp] [--seeds 5] [--only mairl,bc]
        [--iterations N] [--budget MINUTES] [--eval-episodes 100] [--preset cpu|paper|tiny] [--reuse]
        [--keep EARLIER_TABLE3_JSON] [--keep-figures]
        [--runs-dir runs/table3] [--out docs/results/table3.json] [--plot-only] [--dry-run] [-- EXTRA CLI FLAGS]

Each (env, method, seed) is one `python -m mairl_jax.cli --env ENV --algo A --reward-input R --seed S
--run-dir RUNS/ENV/A-R-sS --force-new --train.eval-episodes E` process (as experiments/table2_mujoco.py, whose
runner it reuses); `--preset P` adds `--preset P` (default: the CLI's own choice, `cpu` on a CPU and `paper` on
a GPU), `--iterations N` adds `--train.iterations N` (without it, MAIRL(s,a)+ET / +ET3 get VARIANT_ITERATIONS'
2400 / 1200), `--budget M` adds `--train.max-minutes M` (each run stops at a chunk boundary after M minutes and is
evaluated normally), flags after `--` are appended.

The envs' return is their success indicator (envs/ur5.py), so a run's return_mean is its success rate over E
test episodes with the stochastic policy, return_mean_action with the mean action. Writes
docs/results/table3.json (per (env, method): mean and std over seeds of both success rates, env steps, wall
seconds; per-seed values; the command; commit; device; plus the expert and random rows from
mairl_jax/data/experts/ENV_meta.json), docs/results/table3.md (one table per env, with the paper's real-robot
numbers beside ours), table3_curves_ENV.png (success over env steps: stochastic-policy evaluation every chunk,
mean and min-max band over seeds) and, per env, rollout_ENV_{mairl,bc}_{success,failure}.html: mean-action
episodes of the first seed's MAIRL(s,a) and BC policies (experiments/ur5_rollouts.py, mairl_jax.reuse.actor.load; the
first successful and the first failed of 64 test episodes; missing where that policy never / always succeeds).
`--plot-only --keep OLD.json` rebuilds the tables from the runs in --runs-dir, rows and seeds without a run there
taken from OLD.json; `--keep-figures` then leaves the figures (drawn from runs) as they are.
"""
from __future__ import annotations

import argparse
import functools
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from experiments import table2_mujoco as t2
from experiments.tables import RESULTS, ROOT, device, git_commit
from mairl_jax import data

ENVS = ("ur5_reach", "ur5_grasp")
METHODS = (("mairl", "s,a"), ("mairl_et", "s,a"), ("mairl_et3", "s,a"), ("mairl_bc", "s,a"), ("bc", "s"),
           ("mgail", "s,a"), ("gail", "s,a"), ("airl", "s,a"))
# MAIRL(s,a) and MAIRL(s,a)+BC are the paper's generator: the expert term, on by MAIRL's continuous preset, off.
PAPER_GENERATOR = ["--policy.expert-term-weight", "0"]
PLAIN_FLAGS = {"mairl": PAPER_GENERATOR}
# Methods that are an algorithm with fixed flags: key -> (--algo, flags). Not in the paper: MAIRL with a BC term
# in its policy loss (policy.bc_weight, lambda from {1, 10} on ur5_reach seed 0), a row of its own so that
# MAIRL(s,a) stays the paper's pure algorithm. MAIRL(s,a)+ET: the generator's side of AIRL's game on expert
# transitions (policy.expert_term_weight) at the game's own weight 1, not tuned; the policy lr decays linearly,
# as the pure MAIRL(s,a) reach row's does. MAIRL(s,a)+ET3: the same term at weight 3 (the second weight tried,
# after 1 on the same seeds; docs/RESULTS.md, UR5, session of 2026-12-21).
ET_FLAGS = ["--policy.lr-decay", "linear", "--policy.expert-term-weight"]
VARIANTS = {"mairl_bc": ("mairl", ["--policy.bc-weight", "10", *PAPER_GENERATOR]),
            "mairl_et": ("mairl", [*ET_FLAGS, "1"]), "mairl_et3": ("mairl", [*ET_FLAGS, "3"])}
# Iterations of a variant when --iterations is not given (otherwise the preset's): MAIRL(s,a)+ET's grasp curves
# still rose at 1200 (the cpu preset's table runs); both envs get the same 2400 (1.9M env steps). ET3 was run at
# the preset's 1200 (the budget left in its session).
VARIANT_ITERATIONS = {"mairl_et": 2400, "mairl_et3": 1200}
# The paper's Table III (real UR5, 100 test runs): success % of reaching / grasping.
PAPER = {"expert": (100, 100), "MGAIL(s,a)": (45, 14), "GAIL(s,a)": (35, 13), "AIRL(s,a)": (36, 10),
         "MAIRL(s,a)": (52, 21)}
STATS = ("return_mean", "return_mean_action", "wall_s", "env_steps")
NAMES = {"mairl": "MAIRL", "mgail": "MGAIL", "gail": "GAIL", "airl": "AIRL", "bc": "BC"}


def label(algo: str, reward_input: str) -> str:
    """The paper's name of a method: MAIRL(s,a), ..., BC (no reward input); MAIRL(s,a)+BC for mairl_bc."""
    if algo == "bc":
        return "BC"
    base = algo.split("_")[0]
    return f"{NAMES[base]}({reward_input})" + ("+" + algo.split("_", 1)[1].upper() if "_" in algo else "")


def variant_name(env: str, record: dict) -> str:
    """What a record's row runs, named as in every table (variants.label of the config its flags give: "MAIRL(s,a)
    + D-weighted BC (w=3)"); the expert / random rows keep their own names."""
    if record.get("algo") not in dict(METHODS):
        return record["method"]
    from mairl_jax import variants

    algo, ri = record["algo"], record["reward_input"]
    cli_algo, flags = VARIANTS.get(algo, (algo, PLAIN_FLAGS.get(algo, [])))
    return variants.label(t2._parsed(("--env", env, "--algo", cli_algo, "--reward-input", ri, *flags)))


def command(env: str, algo: str, ri: str, seed, rdir, args) -> list[str]:
    """The CLI command of one run (algo: a METHODS key; VARIANTS map it to --algo and flags)."""
    cli_algo, flags = VARIANTS.get(algo, (algo, PLAIN_FLAGS.get(algo, [])))
    cmd = [sys.executable, "-m", "mairl_jax.cli", "--env", env, "--algo", cli_algo, "--reward-input", ri,
           "--seed", str(seed), "--run-dir", str(rdir), "--force-new", "--train.eval-episodes", str(args.eval_episodes),
           *flags]
    if args.preset:
        cmd += ["--preset", args.preset]
    iterations = args.iterations if args.iterations is not None else VARIANT_ITERATIONS.get(algo)
    if iterations is not None:
        cmd += ["--train.iterations", str(iterations)]
    if args.budget is not None:
        cmd += ["--train.max-minutes", str(args.budget)]
    return cmd + list(args.extra)


def plan(args) -> list[tuple]:
    """(env, algo, reward_input, seed, run_dir, command) of every run, in order."""
    return [(env, a, ri, seed, rdir, command(env, a, ri, seed, rdir, args))
            for env in args.envs for a, ri in args.methods for seed in args.seed_list
            for rdir in [t2.run_dir(args.runs_dir, env, a, ri, seed)]]


def template(env: str, algo: str, ri: str, args) -> str:
    """A run's command with `{seed}` for the seed (stored in the records)."""
    cmd = command(env, algo, ri, "{seed}", t2._rel(t2.run_dir(args.runs_dir, env, algo, ri, "{seed}")), args)
    return shlex.join(["python", *cmd[1:]])


def flags_of_run(env: str, algo: str, ri: str, rdir: Path) -> list[str]:
    """The CLI flags a finished run was made with, read back from its config.json: every setting that differs
    from what `--env ENV --algo A --reward-input R --preset P` alone gives now (seed, run dir, force-new aside),
    so that the command reproduces the run with today's defaults."""
    from mairl_jax import cli
    from mairl_jax.config import from_dict, to_dict

    def flat(d, prefix=""):
        return {k: v for key, val in d.items()
                for k, v in (flat(val, f"{prefix}{key}.").items() if isinstance(val, dict) else [(prefix + key, val)])}

    ran = json.loads((rdir / "config.json").read_text())
    cli_algo, _ = VARIANTS.get(algo, (algo, []))
    base = ["--env", env, "--algo", cli_algo, "--reward-input", ri, "--preset", ran["preset"]]
    # through from_dict: a field the run's config.json predates counts as what it loads as (its old default)
    default, made = flat(to_dict(cli.parse(base))), flat(to_dict(from_dict(ran)))
    changed = sorted(k for k in made if made[k] != default.get(k) and k not in ("seed", "run_dir", "force_new"))
    return ["--preset", ran["preset"], *[a for k in changed for a in (f"--{k.replace('_', '-')}", str(made[k]))]]


def reference_records(env: str) -> list[dict]:
    """The expert and random rows of an env from ENV_meta.json (success rates of the scripted expert and of
    uniform random actions over the meta's evaluation episodes)."""
    meta = json.loads((t2.EXPERTS / f"{env}_meta.json").read_text())
    mk = lambda name, v, n: {"env": env, "method": name, "return_mean_action": {"mean": v, "std": 0.0},
                             "return_mean": {"mean": v, "std": 0.0}, "episodes": n,
                             "source": t2._rel(t2.EXPERTS / f"{env}_meta.json")}
    return [mk("expert", meta["expert_return"]["mean"], meta["expert_return"]["episodes"]),
            mk("random", meta["random_return"]["mean"], meta["random_return"]["episodes"])]


def aggregate(env: str, algo: str, ri: str, summaries: list[dict], seeds: list, cmd: str, failed) -> dict:
    """One record: mean/std over the finished seeds of STATS, per-seed values, failures, the command."""
    return {"env": env, "method": label(algo, ri), "algo": algo, "reward_input": ri, "seeds": list(seeds),
            **{k: t2._stat(summaries, k) for k in STATS},
            "per_seed": {k: [s.get(k) for s in summaries] for k in (*STATS, "iterations", "state_digest",
                                                                   "demos_digest")},
            "failed": list(failed), "command": cmd}


def run_all(args) -> list[dict]:
    """Runs the plan (a line per run); returns the records, reference rows first."""
    jobs, records = plan(args), []
    for env in args.envs:
        records += reference_records(env)
        for algo, ri in args.methods:
            summaries, seeds, failed = [], [], []
            for *_, seed, rdir, cmd in [j for j in jobs if j[:3] == (env, algo, ri)]:
                if args.reuse and finished_on_shipped_demos(env, rdir):  # read back, not rerun
                    summary, failure, secs = json.loads((rdir / "summary.json").read_text()), None, 0.0
                else:
                    summary, failure, secs = t2.run_one(cmd, rdir)
                print(f"{env} {label(algo, ri)} seed {seed}: " + (
                    f"success {summary['return_mean']:.2f} / mean action {summary['return_mean_action']:.2f}"
                    if failure is None else f"FAILED (exit {failure['returncode']})") + f" ({secs:.0f} s)", flush=True)
                if failure is None:
                    summaries.append(summary)
                    seeds.append(seed)
                else:
                    failed.append({"seed": seed, **failure})
            records.append(aggregate(env, algo, ri, summaries, seeds, template(env, algo, ri, args), failed))
    return records


def _pct(stat) -> str:
    return "n/a" if stat is None else f"{100 * stat['mean']:.0f} ± {100 * stat['std']:.0f}"


@functools.lru_cache(maxsize=None)  # asked once per row and per reused run: hash each file once
def shipped_demos_digest(env: str) -> str:
    """data.digest of the env's shipped demonstrations (mairl_jax/data/experts/ENV.npz)."""
    return data.digest(data.load(t2.EXPERTS / f"{env}.npz"))


def demos_provenance(env: str, record: dict) -> tuple[int, int]:
    """(runs trained on other demonstrations than the shipped ones, runs whose summary names none: made before
    summaries recorded demos_digest) of a method row; (0, 0) for the reference rows."""
    if "algo" not in record:
        return 0, 0
    digests = record.get("per_seed", {}).get("demos_digest") or [None] * max(1, len(record.get("seeds", [])))
    shipped = shipped_demos_digest(env)
    return sum(d is not None and d != shipped for d in digests), sum(d is None for d in digests)


def finished_on_shipped_demos(env: str, rdir: Path) -> bool:
    """--reuse's test: rdir has a summary.json that names the env's shipped demonstrations."""
    path = rdir / "summary.json"
    return path.exists() and json.loads(path.read_text()).get("demos_digest") == shipped_demos_digest(env)


def env_table(env: str, records: list[dict], meta: dict) -> str:
    """Markdown table of one env: success % (stochastic, mean action), the paper's %, env steps, wall s."""
    col = ENVS.index(env)
    lines = [f"{env}: success % over {meta['eval_episodes']} test episodes per seed, seeds {meta['seeds']}, "
             f"commit {meta['commit'][:10]}, {meta['device']}", "",
             "| method | success % | success % (mean action) | paper (real UR5) % | env steps | wall s |",
             "|---|---|---|---|---|---|"]
    for r in records:
        paper = PAPER.get(r["method"])
        steps = r.get("env_steps")
        name = variant_name(env, r) + (f" ({len(r['seeds'])}/{len(r['seeds']) + len(r['failed'])} seeds)"
                              if r.get("failed") else f" ({len(r['seeds'])} of {len(meta['seeds'])} seeds)"
                              if "seeds" in r and len(r["seeds"]) != len(meta["seeds"]) else "")
        steps = "-" if not steps else f"{steps['mean']:.0f}"
        wall = "-" if not r.get("wall_s") else f"{r['wall_s']['mean']:.0f}"
        lines.append(f"| {name} | {_pct(r['return_mean'])} | {_pct(r['return_mean_action'])} | "
                     f"{'-' if paper is None else paper[col]} | {steps} | {wall} |")
    what = {"expert": "the scripted IK controller", "random": "uniform random actions"}
    notes = [f"- {r['method']}: {what[r['method']]}, {r['episodes']} episodes ({r['source']})"
             for r in records if "source" in r]
    notes += [f"- {variant_name(env, r)} (row {r['method']}): not in the paper: --algo {VARIANTS[r['algo']][0]} "
              f"{' '.join(VARIANTS[r['algo']][1])} (docs/RESULTS.md, UR5)" for r in records if r.get("algo") in VARIANTS]
    notes += [f"- {variant_name(env, r)}: not rerun, the record of an earlier run kept from {r['kept_from']}"
              for r in records if "kept_from" in r]
    notes += [f"- {variant_name(env, r)}: seeds {', '.join(map(str, r['kept_seeds']['seeds']))} of the same command kept from "
              f"{r['kept_seeds']['from']}" for r in records if "kept_seeds" in r]
    provenance = [(variant_name(env, r), *demos_provenance(env, r)) for r in records]
    notes += [f"- {m}: {n} of its runs trained on other demonstrations than the shipped ones" for m, n, _ in provenance
              if n]
    notes += [f"- {m}: {n} of its runs predate summaries naming their demonstrations (demos_digest)"
              for m, _, n in provenance if n]
    notes += [f"- FAILED: {variant_name(env, r)} seed {f['seed']} (exit {f['returncode']}): "
              f"{(f['stderr_tail'] or [''])[-1]}" for r in records for f in r.get("failed", [])]
    return "\n".join(lines + [""] + notes) + "\n"


def learning_curves(env: str, args, path) -> Path:
    """Success (stochastic evaluation) over env steps per method, mean and min-max band over seeds."""
    from mairl_jax.run.logging import read_jsonl
    from mairl_jax.run.plots import seed_band

    runs = {}
    for a, ri in args.methods:
        rows = [[r for r in read_jsonl(d / "metrics.jsonl") if "return_mean" in r]
                for seed in args.seed_list if (d := t2.run_dir(args.runs_dir, env, a, ri, seed)).exists()
                and (d / "metrics.jsonl").exists()]
        runs[label(a, ri)] = [(np.array([r["env_steps"] for r in rs], float), np.array([r["return_mean"] for r in rs]))
                              for rs in rows if rs]
    top = max([c[0].max() for cs in runs.values() for c in cs] + [0.0]) or 1.0
    xs = np.linspace(0.0, top, 41)
    curves = {name: np.stack([np.interp(xs, st, sr, left=np.nan, right=np.nan) if st.max() > 0
                              else np.full(xs.shape, sr[-1]) for st, sr in cs]) for name, cs in runs.items() if cs}
    return Path(seed_band(curves, xs, path, ylabel=f"{env}: success rate (x: env steps, 0..{top:.3g})"))


def write_outputs(records: list[dict], args) -> str:
    """Writes the json, the markdown, the curves and the rollouts; returns the markdown."""
    from experiments import ur5_rollouts

    meta = {"envs": args.envs, "seeds": args.seed_list, "eval_episodes": args.eval_episodes, "commit": git_commit(),
            "device": device(), "paper": PAPER}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**meta, "records": records}, indent=2) + "\n")
    for env in args.envs if not args.keep_figures else []:
        learning_curves(env, args, out.with_name(f"table3_curves_{env}.png"))
        for a, ri in [m for m in (("mairl", "s,a"), ("mairl_bc", "s,a"), ("bc", "s")) if m in args.methods][
                : args.rollouts]:
            print(ur5_rollouts.write(t2.run_dir(args.runs_dir, env, a, ri, args.seed_list[0]), out.parent, env, a))
    table = "\n".join(env_table(env, [r for r in records if r["env"] == env], meta) for env in args.envs)
    out.with_suffix(".md").write_text(table)
    return table


def rewrite_markdown(out: Path) -> int:
    """table3.md from table3.json alone (--markdown-only)."""
    saved = json.loads(out.read_text())
    table = "\n".join(env_table(env, [r for r in saved["records"] if r["env"] == env], saved) for env in saved["envs"])
    out.with_suffix(".md").write_text(table)
    print(table)
    return 0


def parse_args(argv=None) -> argparse.Namespace:
    """The options; everything after a bare `--` is kept as extra CLI flags (args.extra)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cut = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per method")
    p.add_argument("--only", default="", help="comma-separated algos (default: all), run in the given order")
    p.add_argument("--iterations", type=int, default=None, help="--train.iterations N for every run")
    p.add_argument("--budget", type=float, default=None, help="wall-clock minutes per run (--train.max-minutes)")
    p.add_argument("--eval-episodes", type=int, default=100, help="test episodes per seed (paper: 100)")
    p.add_argument("--preset", choices=("cpu", "paper", "tiny"), default=None)
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "table3"))
    p.add_argument("--out", default=str(RESULTS / "table3.json"))
    p.add_argument("--plot-only", action="store_true", help="only rewrite the outputs from --runs-dir's summaries")
    p.add_argument("--keep", default=None, help="--plot-only: an earlier table3.json whose records fill the (env, "
                   "method) rows without a finished run in --runs-dir (marked `kept_from`)")
    p.add_argument("--reuse", action="store_true", help="read back the runs whose summary.json names the "
                   "shipped demonstrations (demos_digest) instead of rerunning them (add seeds to a table)")
    p.add_argument("--keep-figures", action="store_true", help="--plot-only: leave the learning-curve and rollout "
                   "figures as they are (the runs behind some rows are not in --runs-dir); json and markdown only")
    p.add_argument("--markdown-only", action="store_true", help="rewrite only the markdown from the --out json's "
                   "records (its meta and numbers unchanged; the row names as this code gives them)")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    p.add_argument("--rollouts", type=int, default=3, help="rollout html of the first N of MAIRL(s,a), "
                   "MAIRL(s,a)+BC, BC (0: none)")
    args = p.parse_args(argv[:cut])
    args.extra = argv[cut + 1:]
    args.envs = [e for e in args.envs.split(",") if e]
    only = [a for a in args.only.split(",") if a]
    if set(args.envs) - set(ENVS) or not args.envs:
        p.error(f"--envs: choose from {', '.join(ENVS)}")
    if set(only) - {a for a, _ in METHODS}:
        p.error(f"--only: unknown {', '.join(sorted(set(only) - {a for a, _ in METHODS}))}")
    args.methods = [m for a in only for m in METHODS if m[0] == a] if only else list(METHODS)
    args.seed_list = list(range(args.seeds))
    args.runs_dir = Path(args.runs_dir).resolve()
    return args


def _flags_without_run_dir(cmd: str) -> list[str]:
    words = shlex.split(cmd)
    i = words.index("--run-dir") if "--run-dir" in words else len(words)
    return words[:i] + words[i + 2:]


def kept_seeds(kept: dict, cmd: str, have: list) -> list[tuple[int, dict]]:
    """[(seed, summary-like dict)] of a kept record's seeds that `have` lacks, when the kept runs were made with
    the same command as `cmd` up to the run directory (else none: other flags are another experiment)."""
    if _flags_without_run_dir(kept["command"]) != _flags_without_run_dir(cmd):
        return []
    per_seed = kept["per_seed"]
    return [(seed, {k: v[i] for k, v in per_seed.items()}) for i, seed in enumerate(kept["seeds"]) if seed not in have]


def records_from_runs(args) -> list[dict]:
    """The records of --plot-only: every (env, method)'s finished runs' summary.json; a row without any, from
    --keep's file if it has that row (with `kept_from`: that file and its commit); a row with runs takes the seeds
    it lacks from --keep's row where that row's command is the same (`kept_seeds`)."""
    old = json.loads(Path(args.keep).read_text()) if args.keep else {"records": [], "commit": ""}
    # a row --keep's file itself kept names the file and commit it first came from
    kept = {(r["env"], r["method"]): {**r, "kept_from": r.get("kept_from") or f"{args.keep} (commit {old['commit'][:10]})"}
            for r in old["records"] if "algo" in r}
    records = []
    for env in args.envs:
        records += reference_records(env)
        for a, ri in args.methods:
            found = [(seed, d) for seed in args.seed_list
                     if ((d := t2.run_dir(args.runs_dir, env, a, ri, seed)) / "summary.json").exists()]
            sums = [json.loads((d / "summary.json").read_text()) for _, d in found]
            if not found and (env, label(a, ri)) in kept:
                records.append(kept[(env, label(a, ri))])
                continue
            cmd = template(env, a, ri, args)
            if found and (found[0][1] / "config.json").exists():  # the flags the runs were made with, not args'
                run = t2._rel(t2.run_dir(args.runs_dir, env, a, ri, "{seed}"))
                cmd = shlex.join(["python", "-m", "mairl_jax.cli", "--env", env, "--algo", VARIANTS.get(a, (a,))[0],
                                  "--reward-input", ri, "--seed", "{seed}", "--run-dir", str(run),
                                  *flags_of_run(env, a, ri, found[0][1])])
            seeds = [seed for seed, _ in found]
            extra = kept_seeds(kept[(env, label(a, ri))], cmd, seeds) if (env, label(a, ri)) in kept else []
            pairs = sorted([*zip(seeds, sums), *extra], key=lambda p: p[0])
            record = aggregate(env, a, ri, [p[1] for p in pairs], [p[0] for p in pairs], cmd, [])
            if extra:
                record["kept_seeds"] = {"seeds": [p[0] for p in extra],
                                        "from": kept[(env, label(a, ri))]["kept_from"]}
            records.append(record)
    return records


def main(argv=None) -> int:
    """Entry point; returns 0, or 1 if any run failed."""
    args = parse_args(argv)
    if args.dry_run:
        print("\n".join(shlex.join(job[-1]) for job in plan(args)))
        return 0
    if args.markdown_only:
        return rewrite_markdown(Path(args.out))
    records = records_from_runs(args) if args.plot_only else run_all(args)
    print(write_outputs(records, args))
    n_failed = sum(len(r.get("failed", [])) for r in records)
    return 1 if n_failed else 0


if __name__ == "__main__":
    sys.exit(main())
