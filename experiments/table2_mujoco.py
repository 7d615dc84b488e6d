"""Table II (MuJoCo: HalfCheetah, Ant): every method over seeds through the CLI, with learning curves, the table
at the final evaluation, at an equal env-step budget and at an equal wall-clock budget, and the paper's
sample-efficiency claim checked from the runs' metrics.

    python -m experiments.table2_mujoco [--envs halfcheetah,ant] [--seeds 5] [--only KEY,...] [--quick]
        [--preset cpu|gpu|paper|ours|tiny] [--iterations N] [--max-minutes M] [--parallel K] [--sweep] [--reuse]
        [--step-budget STEPS] [--wall-budget SECONDS] [--runs-dir runs/table2] [--out docs/results/table2.json]
        [--plot-only] [--dry-run] [-- EXTRA CLI FLAGS]

Rows (ROWS; `--only` takes row keys or algos, an algo selecting all its rows): expert and random (from
mairl_jax/data/experts/ENV_meta.json), then one CLI run per (env, row, seed):

    bc, gail, gan_gcl, airl_s, airl_sa, mgail     the baselines at the table's preset
    mairl_s, mairl_sa     the paper's MAIRL(s) / MAIRL(s,a) at the table's sizes: the preset plus PAPER_GENERATOR,
                          the flags that turn off every addition variants.label names (variants.with_paper_generator:
                          no expert term, no BC term, no BC init, no critic)
    mairl_ours            MAIRL(s,a) at the preset as it is: + D-weighted BC (w=1) (the expert term)
    mairl_control         the same loss with D frozen at its random init (`--disc.lr 0`): the expert term's control

Each row's label is variants.label of the config its command gives (cli.parse), so the table says what ran;
variants.describe (the label and every other deviation from the paper's preset) is in the notes.

A run is `python -m mairl_jax.cli --env ENV --algo A --reward-input R --seed S --run-dir RUNS/ENV/NAME-RI-sS
--force-new --preset P [row flags] [--train.iterations N] [--train.max-minutes M] [EXTRA]`. P is --preset, or
`tiny` with --quick, or else the CLI's own choice for this machine (`cpu` on a CPU, `gpu` on an accelerator: found
in a child process, so this process never holds the accelerator). `--max-minutes M` is the equal wall-clock budget
(every run stops at the first chunk boundary past M minutes); `--iterations N` sets every run's but BC's (its
iterations are gradient steps). `--parallel K` runs K processes at a time. With `--sweep` a row whose algorithm
sweeps is one `python -m mairl_jax.sweep --seeds N ...` of the same flags (all its seeds in one program).
`--reuse` reads back every run whose summary.json exists and whose config.json is the config its command gives
(the run dir's place aside; a swept row only if all its seeds are), instead of rerunning it: a table can be
assembled from runs made elsewhere (a GPU machine's RUNS brought back; pass the same --preset / --iterations /
--max-minutes / extra flags). After a run
this script writes RUN/table2_provenance.json (device, commit, command, process seconds), so each row says
where its runs ran; a run without one says `unknown`.

Outputs (--out, default docs/results/table2.json, and .md / .png beside it):
  - per (env, row): the final evaluation (summary.json: normalized return of the sampled policy and of the mean
    action, returns, env steps, wall s), the normalized returns at an equal env-step budget (default: the env steps
    every run with env interaction reached; --step-budget) and at an equal wall-clock budget (default: 60 M with
    --max-minutes, else the wall clock every such run reached; --wall-budget) from the last evaluation at or before
    the budget; each as mean, 95 % bootstrap CI over seeds (tables.bootstrap_ci: numpy, fixed seed, 10k resamples)
    and the IQM over seeds (tables.iqm); per-seed values and learning curves (every evaluation: env steps, wall s,
    normalized returns); preset, device, commit and the command (`{seed}` for the seed).
  - per env, the sample-efficiency claim: the env steps (and wall s) at which each row's mean normalized return
    over seeds (sampled and mean action separately) first reaches TARGET (0.8), from metrics.jsonl's evaluation
    rows alone, and the verdict "MAIRL(s,a) reaches 0.8 in fewer env steps than AIRL(s,a) and GAIL": true, false,
    not reached (MAIRL(s,a) never does) or undetermined (a comparator stopped short of MAIRL(s,a)'s env steps
    without reaching it, or did not run); and whether MAIRL(s,a)'s final score (its last evaluation) is not lower
    than theirs. Computed for the paper's MAIRL(s,a) (`verdict`) and for mairl_ours (`verdicts`).
  - table2.png: normalized return over env steps and over wall clock, sampled and mean action, per env (mean over
    seeds, min-max band).
Producing the table (5 seeds, both envs, 100 runs):
    CPU:  python -m experiments.table2_mujoco --seeds 5 --max-minutes 20 --parallel 2 --step-budget 2000000
          (about 17 h: 100 runs of 20 minutes, two at a time)
    GPU:  python -m experiments.table2_mujoco --seeds 5 --sweep --preset gpu --iterations N [--max-minutes M]
          --sweep runs each row whose algorithm sweeps (all but BC) as ONE program of all its seeds (mairl_jax.sweep;
          seed S's files in RUNS/ENV/NAME-RI/base/seed_S); keep --parallel 1: rows as processes side by side on one
          card made no more progress in sum (docs/RESULTS.md, Table II). experiments/commands/table2_gpu.txt is the
          GPU machine's list. Then, with RUNS brought back, the same command plus `--reuse` assembles the table
          wherever it is run (the rows keep the GPU's device string; BC can run there, on a CPU).

Every row's config is first checked as the CLI checks it (validate.check_config): a row it refuses is a warning on
stderr, dry run included (mairl_control's `--disc.lr 0` while validate wants disc.lr > 0).
A failed run is recorded under its row's `failed` (return code, last stderr lines) and the others go on; the exit
code is 1 if any run failed. `--plot-only` only redraws table2.png from --runs-dir; `--dry-run` prints every
command and exits.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import shlex
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from experiments.tables import (EXPERTS, RESULTS, ROOT, fmt_ci, git_commit, parent_on_cpu, probe_device,  # noqa: F401
                                run_dir, run_many, run_one, seed_stats)
from experiments.tables import fmt as _fmt  # noqa: F401  (table3_ur5 and tests use these names here)
from experiments.tables import rel as _rel
from experiments.tables import stat as _stat  # noqa: F401

ENVS = ("halfcheetah", "ant")
TARGET = 0.8
PROVENANCE = "table2_provenance.json"
# variants.with_paper_generator as flags: every addition variants.label names, off.
PAPER_GENERATOR = ("--policy.expert-term-weight", "0", "--policy.bc-weight", "0", "--critic.kind", "none")


@dataclasses.dataclass(frozen=True)
class Row:
    key: str
    """--only name."""
    algo: str
    reward_input: str
    flags: tuple = ()
    """CLI flags of the row, after the preset."""
    name: str = ""
    """Stem of the run directories (default: the algo): RUNS/ENV/NAME-RI-sSEED."""
    interacts: bool = True
    """The method collects env steps (False: BC, whose iterations are gradient steps: --iterations leaves them)."""

    @property
    def stem(self) -> str:
        return self.name or self.algo


ROWS = (
    Row("bc", "bc", "s", interacts=False), Row("gail", "gail", "s"), Row("gan_gcl", "gan_gcl", "s"),
    Row("airl_s", "airl", "s"), Row("airl_sa", "airl", "s,a"), Row("mgail", "mgail", "s"),
    Row("mairl_s", "mairl", "s", PAPER_GENERATOR), Row("mairl_sa", "mairl", "s,a", PAPER_GENERATOR),
    Row("mairl_ours", "mairl", "s,a", (), "mairl_ours"),
    Row("mairl_control", "mairl", "s,a", ("--disc.lr", "0"), "mairl_control"),
)
BY_KEY = {r.key: r for r in ROWS}
# The sample-efficiency claim: these rows against the comparators.
CLAIM_ROWS, COMPARATORS = ("mairl_sa", "mairl_ours"), ("airl_sa", "gail")
FINAL = ("normalized_return", "normalized_return_mean_action", "return_mean", "return_mean_action", "env_steps",
         "wall_s")
CURVE = {"sampled": "normalized_return", "mean_action": "normalized_return_mean_action"}


# ---------------------------------------------------------------------------------------------------- the plan
def command(env: str, row: Row, seed, rdir, preset: str, iterations=None, max_minutes=None, extra=(),
            seeds: int | None = None) -> list[str]:
    """The CLI command of one run; with `seeds`, the sweep command of seeds 0..seeds-1 (rdir: its --run-dir)."""
    head = ["-m", "mairl_jax.cli"] if seeds is None else ["-m", "mairl_jax.sweep", "--seeds", str(seeds)]
    seed_flag = ["--seed", str(seed)] if seeds is None else []
    cmd = [sys.executable, *head, "--env", env, "--algo", row.algo, "--reward-input", row.reward_input, *seed_flag,
           "--run-dir", str(rdir), "--force-new", "--preset", preset, *row.flags]
    if iterations is not None and row.interacts:
        cmd += ["--train.iterations", str(iterations)]
    if max_minutes is not None:
        cmd += ["--train.max-minutes", str(max_minutes)]
    return cmd + list(extra)


def swept(row: Row, args) -> bool:
    """With --sweep, a row whose algorithm has a vmappable program runs all its seeds as one sweep."""
    from mairl_jax import algos

    return args.sweep and algos.supports(row.algo, algos.SWEEP)


def sweep_root(args, env: str, row: Row) -> Path:
    """A swept row's --run-dir: RUNS/ENV/NAME-RI; seed S's files are in its base/seed_S."""
    return Path(args.runs_dir) / env / f"{row.stem}-{row.reward_input.replace(',', '')}"


def seed_dir(args, env: str, row: Row, seed) -> Path:
    """The directory of one seed's run files (summary.json, metrics.jsonl, config.json)."""
    if swept(row, args):
        return sweep_root(args, env, row) / "base" / f"seed_{seed}"
    return run_dir(args.runs_dir, env, row.stem, row.reward_input, seed)


def cli_command(env: str, row: Row, seed, args, rdir) -> list[str]:
    return command(env, row, seed, rdir, args.preset, args.iterations, args.max_minutes, args.extra)


def job_command(env: str, row: Row, seed, args, rdir=None) -> list[str]:
    """The command that makes seed's run: its CLI run, or its row's sweep (the same for every seed)."""
    if swept(row, args):
        root = sweep_root(args, env, row) if rdir is None else rdir
        return command(env, row, 0, root, args.preset, args.iterations, args.max_minutes, args.extra, args.seeds)
    return cli_command(env, row, seed, args, seed_dir(args, env, row, seed) if rdir is None else rdir)


def template(env: str, row: Row, args) -> str:
    """A row's command with `{seed}` for the seed (stored in the records)."""
    rdir = _rel(sweep_root(args, env, row) if swept(row, args) else seed_dir(args, env, row, "{seed}"))
    return shlex.join(["python", *job_command(env, row, "{seed}", args, rdir)[1:]])


def plan(args) -> list[tuple]:
    """Every job in order: (env, row, seeds, their run dirs, command); a swept row is one job for all seeds."""
    jobs = []
    for env in args.envs:
        for row in args.rows:
            groups = [args.seed_list] if swept(row, args) else [[s] for s in args.seed_list]
            jobs += [(env, row, seeds, [seed_dir(args, env, row, s) for s in seeds],
                      job_command(env, row, seeds[0], args)) for seeds in groups]
    return jobs


@functools.lru_cache(maxsize=None)
def _parsed(cli_args: tuple):
    from mairl_jax import cli

    return cli.parse(list(cli_args))


def effective_config(env: str, row: Row, args, seed=0, rdir=None):
    """The Config a run's command gives (cli.parse of its flags)."""
    return _parsed(tuple(cli_command(env, row, seed, args, rdir or "runs/table2-label")[3:]))


def row_label(env: str, row: Row, args) -> tuple[str, str]:
    """(variants.label, variants.describe) of the row's effective config."""
    from mairl_jax import variants

    cfg = effective_config(env, row, args)
    return variants.label(cfg), variants.describe(cfg)


def preflight(args) -> list[str]:
    """One line per (env, row) whose config the CLI would refuse (validate.check_config), so that a dry run says
    so before hours of the other rows; those runs fail at once and are recorded as failed."""
    from mairl_jax import validate

    lines = []
    for env in args.envs:
        for row in args.rows:
            try:
                validate.check_config(effective_config(env, row, args))
            except ValueError as err:
                lines.append(f"warning: {env} {row.key}: the CLI refuses this row's config: {err}")
    return lines


# ---------------------------------------------------------------------------------------------------- the runs
def reusable(env: str, row: Row, seed, rdir: Path, args) -> bool:
    """--reuse's test: rdir holds summary.json and a config.json equal to what the run's command gives (where the
    run dir is aside; fields the saved file predates count as their defaults)."""
    from mairl_jax.store.rundir import ConfigMismatchError, check_config, config_defaults, run_record

    if not ((rdir / "summary.json").is_file() and (rdir / "config.json").is_file()):
        return False
    cfg = dataclasses.replace(effective_config(env, row, args), seed=int(seed), run_dir=str(rdir))
    try:
        return check_config(rdir, run_record(cfg), missing_as=config_defaults()) == {}
    except ConfigMismatchError:
        return False


def execute(cmd: list[str], rdirs: list[Path], device: str, commit: str) -> list[tuple]:
    """run_many, then RUN/table2_provenance.json in each seed's dir that succeeded; [(summary, failure, secs)]."""
    for rdir in rdirs:
        (rdir / PROVENANCE).unlink(missing_ok=True)
    outcomes, secs = run_many(cmd, rdirs)
    for rdir, (summary, failure) in zip(rdirs, outcomes):
        if failure is None:
            (rdir / PROVENANCE).write_text(json.dumps({"device": device, "commit": commit, "command": shlex.join(cmd),
                                                       "process_s": secs}, indent=2) + "\n")
    return [(summary, failure, secs) for summary, failure in outcomes]


def progress_line(env: str, method: str, seed, summary: dict | None, failure: dict | None, secs: float,
                  reused: bool = False) -> str:
    """One line per finished run: method, seed, normalized returns (or the failure), seconds."""
    if failure is not None:
        last = failure["stderr_tail"][-1] if failure["stderr_tail"] else ""
        return f"{env} {method} seed {seed}: FAILED (exit {failure['returncode']}) {last} ({secs:.0f} s)"
    how = "reused" if reused else f"{secs:.0f} s"
    return (f"{env} {method} seed {seed}: normalized_return={summary['normalized_return']:.3f} "
            f"mean action {summary.get('normalized_return_mean_action', float('nan')):.3f} ({how})")


def run_all(args) -> dict:
    """Runs (or with --reuse reads back) every job of the plan; {(env, key, seed): (summary, failure, secs,
    reused)}. A swept row is reused only if all its seeds are."""
    from mairl_jax import variants

    results, todo = {}, []
    for env, row, seeds, rdirs, cmd in plan(args):
        name = variants.label(effective_config(env, row, args))
        if args.reuse and all(reusable(env, row, s, d, args) for s, d in zip(seeds, rdirs)):
            for seed, rdir in zip(seeds, rdirs):
                summary = json.loads((rdir / "summary.json").read_text())
                results[(env, row.key, seed)] = (summary, None, 0.0, True)
                print(progress_line(env, name, seed, summary, None, 0.0, True), flush=True)
        else:
            todo.append((env, row, seeds, rdirs, cmd, name))
    commit = git_commit()
    with ThreadPoolExecutor(max_workers=max(1, args.parallel)) as pool:  # threads only wait on CLI processes
        futures = {pool.submit(execute, cmd, rdirs, args.device, commit): (env, row, seeds, name)
                   for env, row, seeds, rdirs, cmd, name in todo}
        for fut in as_completed(futures):
            env, row, seeds, name = futures[fut]
            for seed, (summary, failure, secs) in zip(seeds, fut.result()):
                results[(env, row.key, seed)] = (summary, failure, secs, False)
                print(progress_line(env, name, seed, summary, failure, secs), flush=True)
    return results


# ---------------------------------------------------------------------------------------------- reading a run
def curve_rows(rdir: Path, summary: dict | None = None) -> list[dict]:
    """The evaluation rows of a run's metrics.jsonl (those with return_mean): env_steps, wall_s and the normalized
    returns (by summary.json's expert and random returns), sampled and mean action ([] without rows or summary)."""
    from mairl_jax.run.logging import read_jsonl

    if summary is None:
        if not (rdir / "summary.json").is_file():
            return []
        summary = json.loads((rdir / "summary.json").read_text())
    lo, hi = summary.get("random_return"), summary.get("expert_return")
    if lo is None or hi is None or hi == lo or not (rdir / "metrics.jsonl").is_file():
        return []
    norm = lambda v: None if v is None else float((v - lo) / (hi - lo))
    return [{"env_steps": int(r.get("env_steps", 0)), "wall_s": float(r.get("wall_s", 0.0)),
             "normalized_return": norm(r["return_mean"]), "normalized_return_mean_action": norm(r.get("return_mean_action"))}
            for r in read_jsonl(rdir / "metrics.jsonl") if r.get("return_mean") is not None]


def at_budget(rows: list[dict], key: str, axis: str, budget: float):
    """`key` of the last evaluation row with rows[axis] <= budget; None if there is none."""
    within = [r for r in rows if r[axis] <= budget and r.get(key) is not None]
    return within[-1][key] if within else None


def first_reach(seed_rows: list[list[dict]], key: str, target: float = TARGET) -> dict:
    """The first env steps at which the mean over seeds of `key` reaches target. At each evaluated env-step count x
    (of any seed) up to the env steps every seed reached, a seed's value is its last evaluation at or before x;
    x counts only once every seed has one. {reached, env_steps, wall_s (the slowest seed's at that evaluation),
    value, horizon (the env steps every seed reached)}."""
    seed_rows = [[r for r in rows if r.get(key) is not None] for rows in seed_rows]
    if not seed_rows or not all(seed_rows):
        return {"reached": False, "env_steps": None, "wall_s": None, "value": None, "horizon": None}
    horizon = min(rows[-1]["env_steps"] for rows in seed_rows)
    best = None
    for x in sorted({r["env_steps"] for rows in seed_rows for r in rows if r["env_steps"] <= horizon}):
        last = [[r for r in rows if r["env_steps"] <= x] for rows in seed_rows]
        if not all(last):
            continue
        value = float(np.mean([rs[-1][key] for rs in last]))
        best = value if best is None else max(best, value)
        if value >= target:
            return {"reached": True, "env_steps": int(x), "wall_s": float(max(rs[-1]["wall_s"] for rs in last)),
                    "value": value, "horizon": int(horizon)}
    return {"reached": False, "env_steps": None, "wall_s": None, "value": best, "horizon": int(horizon)}


def claim_verdict(reach: dict, claimant: str, comparators=COMPARATORS, names=None) -> tuple[str, str]:
    """(verdict, why) of "claimant reaches the target in fewer env steps than every comparator": reach maps row keys
    to first_reach results. 'not reached' (the claimant never does), 'false' (a comparator reaches it in as few or
    fewer), 'undetermined' (a comparator missing, or stopped short of the claimant's env steps without reaching it),
    else 'true'. names: {row key: label} for the explanation."""
    n = lambda k: (names or {}).get(k, k)
    mine = reach.get(claimant)
    if mine is None or not mine["reached"]:
        return "not reached", f"{n(claimant)} does not reach it"
    steps, short = mine["env_steps"], []
    for c in comparators:
        other = reach.get(c)
        if other is not None and other["reached"] and other["env_steps"] <= steps:
            return "false", f"{n(c)} reaches it at {other['env_steps']} env steps, {n(claimant)} at {steps}"
        if other is None or (not other["reached"] and (other["horizon"] or 0) < steps):
            short.append(c)
    if short:
        return "undetermined", (f"{', '.join(map(n, short))} not run or stopped before {steps} env steps without "
                                "reaching it")
    return "true", f"{n(claimant)} at {steps} env steps; " + ", ".join(
        f"{n(c)} at {reach[c]['env_steps']}" if reach[c]["reached"] else f"{n(c)} not within {reach[c]['horizon']}"
        for c in comparators)


def final_score(seed_rows: list[list[dict]], key: str):
    """Mean over seeds of `key` at each seed's last evaluation row; None without rows."""
    vals = [[r for r in rows if r.get(key) is not None] for rows in seed_rows]
    return float(np.mean([v[-1][key] for v in vals])) if vals and all(vals) else None


def sample_efficiency(env_runs: dict, labels: dict, target: float = TARGET) -> dict:
    """The claim of one env from its runs' metrics rows: env_runs {row key: [per-seed curve rows]}, labels {row
    key: label}. {target, methods: {row key: {method, sampled, mean_action}}, verdict, verdicts, final_not_lower}."""
    out = {"target": target, "methods": {}, "verdicts": {}}
    reach = {kind: {} for kind in CURVE}
    for key, seed_rows in env_runs.items():
        out["methods"][key] = {"method": labels[key]}
        for kind, field in CURVE.items():
            reach[kind][key] = first_reach(seed_rows, field, target)
            out["methods"][key][kind] = reach[kind][key]
    names = lambda keys: " and ".join(labels.get(k, BY_KEY[k].key) for k in keys)
    for claimant in CLAIM_ROWS:
        if not env_runs.get(claimant):  # a claim of a row that did not run: none
            continue
        claim = f"{labels[claimant]} reaches {target:g} in fewer env steps than {names(COMPARATORS)}"
        verdict = {"claim": claim}
        for kind, field in CURVE.items():
            verdict[kind], verdict[f"{kind}_why"] = claim_verdict(reach[kind], claimant, names=labels)
            mine = final_score(env_runs.get(claimant, []), field)
            theirs = {labels.get(c, c): final_score(env_runs.get(c, []), field) for c in COMPARATORS}
            known = mine is not None and all(v is not None for v in theirs.values())
            verdict[f"{kind}_final"] = {"mine": mine, "theirs": theirs,
                                        "not_lower": bool(all(mine >= v for v in theirs.values())) if known else None}
        out["verdicts"][claimant] = verdict
    out["verdict"] = out["verdicts"].get(CLAIM_ROWS[0])
    return out


# ------------------------------------------------------------------------------------------------- the records
def expert_records(env: str, experts_dir=EXPERTS) -> list[dict]:
    """The expert and random rows of an env from ENV_meta.json (the deterministic PPO expert over its demo
    episodes: its return goes in the mean-action column; random: uniform random actions); n/a if missing."""
    path = Path(experts_dir) / f"{env}_meta.json"
    empty = {k: None for k in FINAL}
    if not path.exists():
        return [{"env": env, "method": m, "key": m, "final": dict(empty), "note": f"n/a: {_rel(path)} missing"}
                for m in ("expert", "random")]
    meta = json.loads(path.read_text())
    exp, rnd = meta["expert_return"], meta["random_return"]
    out = []
    for name, r, norm in (("expert", exp, 1.0), ("random", rnd, 0.0)):
        final = dict(empty)
        final["return_mean_action"] = {"mean": float(r["mean"]), "std": float(r["std"]), "ci95": None, "iqm": None,
                                       "n": r.get("episodes")}
        if exp["mean"] != rnd["mean"]:
            final["normalized_return_mean_action"] = {"mean": norm, "std": 0.0, "ci95": None, "iqm": None, "n": None}
        out.append({"env": env, "method": name, "key": name, "final": final, "source": _rel(path),
                    "episodes": r.get("episodes")})
    return out


def _run_info(rdir: Path) -> dict:
    """preset (config.json), device, commit, command (table2_provenance.json) of a run; `unknown` where missing."""
    info = {"preset": None, "device": "unknown (no table2_provenance.json)", "commit": None, "command": None}
    try:
        info["preset"] = json.loads((rdir / "config.json").read_text()).get("preset")
    except (OSError, ValueError):
        pass
    try:
        info.update({k: v for k, v in json.loads((rdir / PROVENANCE).read_text()).items() if k in info})
    except (OSError, ValueError):
        pass
    return info


def _one(values: list) -> str | None:
    """The value if all equal, else them joined by '; '."""
    vals = list(dict.fromkeys(v for v in values if v is not None))
    return None if not vals else vals[0] if len(vals) == 1 else "; ".join(map(str, vals))


def has_env_steps(seed_rows: list[list[dict]]) -> bool:
    return any(r["env_steps"] > 0 for rows in seed_rows for r in rows)


def budgets(env_runs: dict, args) -> dict:
    """The equal budgets of an env: env steps (--step-budget, else the least final env steps over every run with
    env interaction) and wall s (--wall-budget, else 60 x --max-minutes, else the least final wall s over them)."""
    finals = [rows[-1] for seed_rows in env_runs.values() if has_env_steps(seed_rows) for rows in seed_rows if rows]
    steps, how_steps = args.step_budget, "--step-budget"
    if steps is None:
        steps = min((r["env_steps"] for r in finals), default=None)
        how_steps = "the env steps every run with env interaction reached"
    wall, how_wall = args.wall_budget, "--wall-budget"
    if wall is None and args.max_minutes is not None:
        wall, how_wall = 60.0 * args.max_minutes, "--max-minutes (every run's train.max-minutes)"
    if wall is None:
        wall = min((r["wall_s"] for r in finals), default=None)
        how_wall = "the wall clock every run with env interaction reached"
    return {"env_steps": steps, "env_steps_from": how_steps, "wall_s": wall, "wall_s_from": how_wall}


def _curve_record(rows: list[dict]) -> dict:
    return {k: [None if r[k] is None else round(r[k], 5) if isinstance(r[k], float) else r[k] for r in rows]
            for k in ("env_steps", "wall_s", *CURVE.values())}


def build_records(args, results: dict) -> tuple[list[dict], dict, dict]:
    """(records, sample efficiency per env, budgets per env) from the runs' results, summary.json, metrics.jsonl
    and table2_provenance.json."""
    records, efficiency, env_budgets = [], {}, {}
    for env in args.envs:
        per_row, labels = {}, {}
        for row in args.rows:
            labels[row.key] = row_label(env, row, args)[0]
            seeds = [s for s in args.seed_list if results.get((env, row.key, s), (None,))[0] is not None]
            rdirs = {s: seed_dir(args, env, row, s) for s in args.seed_list}
            per_row[row.key] = {s: curve_rows(rdirs[s], results[(env, row.key, s)][0]) for s in seeds}
        for key in COMPARATORS + CLAIM_ROWS:  # the claim names its rows even where they did not run
            labels.setdefault(key, row_label(env, BY_KEY[key], args)[0])
        env_runs = {k: [rows for rows in v.values()] for k, v in per_row.items()}
        b = env_budgets[env] = budgets(env_runs, args)
        efficiency[env] = sample_efficiency({k: v for k, v in env_runs.items() if v}, labels)
        records += expert_records(env)
        for row in args.rows:
            label, describe = row_label(env, row, args)
            got = {s: results[(env, row.key, s)] for s in args.seed_list if (env, row.key, s) in results}
            seeds = [s for s, r in got.items() if r[0] is not None]
            sums = [got[s][0] for s in seeds]
            infos = [_run_info(seed_dir(args, env, row, s)) for s in seeds]
            curves = per_row[row.key]
            rec = {"env": env, "key": row.key, "method": label, "describe": describe, "algo": row.algo,
                   "reward_input": row.reward_input, "flags": list(row.flags), "seeds": seeds,
                   "preset": _one([i["preset"] for i in infos]) or args.preset,
                   "device": _one([i["device"] for i in infos]), "per_seed_device": [i["device"] for i in infos],
                   "per_seed_commit": [i["commit"] for i in infos], "reused": [got[s][3] for s in seeds],
                   "final": {k: seed_stats([s.get(k) for s in sums]) for k in FINAL}}
            for name, axis in (("at_env_steps", "env_steps"), ("at_wall_clock", "wall_s")):
                budget = b[axis]
                vals = {f: [None if budget is None else at_budget(curves[s], f, axis, budget) for s in seeds]
                        for f in CURVE.values()}
                rec[name] = {"budget": budget, **{f: seed_stats(v) for f, v in vals.items()},
                             "per_seed": vals, "seeds_within": sum(v is not None for v in vals[CURVE["sampled"]])}
            rec["to_target"] = efficiency[env]["methods"].get(row.key) if seeds else None
            rec["per_seed"] = {k: [s.get(k) for s in sums] for k in (*FINAL, "iterations", "state_digest",
                                                                     "demos_digest")}
            rec["per_seed"]["process_s"] = [got[s][2] if not got[s][3] else None for s in seeds]
            rec["curves"] = {str(s): _curve_record(curves[s]) for s in seeds}
            rec["failed"] = [{"seed": s, **r[1]} for s, r in got.items() if r[1] is not None]
            rec["command"] = template(env, row, args)
            records.append(rec)
    return records, efficiency, env_budgets


# ------------------------------------------------------------------------------------------------- the markdown
def _s(stat, digits=2, iqm=True) -> str:
    """'mean [lo, hi] | iqm' cells of a seed_stats record (reference rows: the mean alone)."""
    if stat is None:
        return "n/a | n/a" if iqm else "n/a"
    if stat.get("ci95") is None:
        cell = f"{stat['mean']:.{digits}f}"
        return f"{cell} | -" if iqm else cell
    return f"{fmt_ci(stat, digits)} | {stat['iqm']:.{digits}f}" if iqm else fmt_ci(stat, digits)


def _name(rec: dict, n_seeds: int) -> str:
    name = rec["method"]
    if "seeds" in rec and rec.get("failed"):
        name += f" ({len(rec['seeds'])}/{len(rec['seeds']) + len(rec['failed'])} seeds)"
    elif "seeds" in rec and len(rec["seeds"]) != n_seeds:
        name += f" ({len(rec['seeds'])} of {n_seeds} seeds)"
    return name


def _steps(x) -> str:
    return "n/a" if x is None else f"{x:,.0f}"


def _mean(stat, digits=0) -> str:
    return "n/a" if stat is None else f"{stat['mean']:,.{digits}f}"


def env_markdown(env: str, records: list[dict], eff: dict, budget: dict, meta: dict) -> str:
    """The markdown of one env: the final table, the two equal-budget tables, the sample-efficiency table and
    verdicts, the rows' commands and deviations, the failures."""
    n = len(meta["seeds"])
    runs = [r for r in records if "seeds" in r]
    quick = " — QUICK smoke run (--preset tiny)" if meta["quick"] else ""
    out = [f"## {env}{quick}", "",
           f"Seeds {meta['seeds']}; table commit {meta['commit'][:10]}, assembled on {meta['device']}; preset "
           f"{meta['preset']}. Normalized returns: mean [95% bootstrap CI] over seeds | IQM over seeds (sampled "
           "policy; mean action). Each row's preset and the device its runs ran on are columns.", "",
           "### Final evaluation (summary.json)", "",
           "| method | preset | device | normalized return | IQM | normalized return (mean action) | IQM | return "
           "| return (mean action) | env steps | wall s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        f = r["final"]
        out.append(f"| {_name(r, n)} | {r.get('preset') or '-'} | {r.get('device') or '-'} | "
                   f"{_s(f['normalized_return'])} | {_s(f['normalized_return_mean_action'])} | "
                   f"{_s(f['return_mean'], 1, False)} | {_s(f['return_mean_action'], 1, False)} | "
                   f"{_mean(f['env_steps'])} | {_mean(f['wall_s'])} |")
    for name, axis, what in (("at_env_steps", "env_steps", "env-step"), ("at_wall_clock", "wall_s", "wall-clock")):
        b = budget[axis]
        unit = f"{_steps(b)} env steps" if axis == "env_steps" else ("n/a" if b is None else f"{b:,.0f} s")
        out += ["", f"### At an equal {what} budget: {unit} ({budget[axis + '_from']}); each seed's last evaluation "
                "at or before it", "", "| method | device | normalized return | IQM | normalized return (mean action) "
                "| IQM | seeds within |", "|---|---|---|---|---|---|---|"]
        for r in runs:
            a = r[name]
            out.append(f"| {_name(r, n)} | {r.get('device') or '-'} | {_s(a['normalized_return'])} | "
                       f"{_s(a['normalized_return_mean_action'])} | {a['seeds_within']}/{len(r['seeds'])} |")
    tgt = eff["target"]
    out += ["", f"### Sample efficiency: env steps (wall s) at which the mean normalized return over seeds first "
            f"reaches {tgt:g} (metrics.jsonl evaluations)", "",
            "| method | sampled policy | mean action |", "|---|---|---|"]

    def reach_cell(x):
        if x is None:
            return "n/a"
        if x["reached"]:
            return f"{_steps(x['env_steps'])} ({x['wall_s']:,.0f} s)"
        best = "n/a" if x["value"] is None else f"{x['value']:.2f}"
        return f"not reached (best {best} within {_steps(x['horizon'])})"

    for r in runs:
        t = r.get("to_target") or {}
        out.append(f"| {_name(r, n)} | {reach_cell(t.get('sampled'))} | {reach_cell(t.get('mean_action'))} |")
    out.append("")
    for key, v in eff["verdicts"].items():
        out.append(f"- **{v['claim']}**: sampled policy **{v['sampled']}** ({v['sampled_why']}); mean action "
                   f"**{v['mean_action']}** ({v['mean_action_why']}).")
        for kind in CURVE:
            fin = v[f"{kind}_final"]
            theirs = ", ".join(f"{k} {'n/a' if x is None else f'{x:.2f}'}" for k, x in fin["theirs"].items())
            mine = "n/a" if fin["mine"] is None else f"{fin['mine']:.2f}"
            word = {True: "true", False: "false", None: "n/a"}[fin["not_lower"]]
            out.append(f"  - final score not lower ({kind.replace('_', ' ')}, last evaluation): **{word}** ({mine} vs "
                       f"{theirs})")
    out += ["", "### Rows", ""]
    for r in records:
        if "seeds" not in r:
            out.append(f"- {r['method']}: " + (r["note"] if r.get("note") else
                       f"the PPO expert's mean-action return over its {r['episodes']} demonstration episodes"
                       if r["method"] == "expert" else f"uniform random actions, {r['episodes']} episodes")
                       + (f" ({r['source']})" if r.get("source") else ""))
            continue
        devs = sorted({d for d in r["per_seed_device"]})
        commits = sorted({c[:10] for c in r["per_seed_commit"] if c})
        out.append(f"- {r['method']} (`{r['key']}`): `{r['command']}`; what runs: {r['describe']}; preset "
                   f"{r.get('preset')}; device {', '.join(devs) or 'n/a'}; run commit {', '.join(commits) or 'n/a'}")
        for fl in r.get("failed", []):
            last = fl["stderr_tail"][-1] if fl["stderr_tail"] else ""
            out.append(f"  - FAILED: seed {fl['seed']} (exit {fl['returncode']}): {last}")
    return "\n".join(out) + "\n"


def markdown(records: list[dict], efficiency: dict, env_budgets: dict, meta: dict) -> str:
    head = [f"# Table II (MuJoCo), regenerated by `{meta['command']}`", "", ""]
    return "\n".join(head) + "\n".join(env_markdown(env, [r for r in records if r["env"] == env], efficiency[env],
                                                     env_budgets[env], meta) for env in meta["envs"])


# ------------------------------------------------------------------------------------------------- the figure
def draw(args, path) -> Path:
    """table2.png: per env (rows) the normalized return over env steps and over wall clock, sampled policy and
    mean action (columns); per row the mean over seeds (line) and min-max (band) on a common grid, each seed's
    curve held from its last evaluation, no value before its first or after its last. A row without env steps
    (BC) is a dashed line at its final evaluations' mean on the env-step panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mairl_jax import variants

    panels = [("env_steps", "sampled"), ("env_steps", "mean_action"), ("wall_s", "sampled"), ("wall_s", "mean_action")]
    fig, axes = plt.subplots(len(args.envs), 4, figsize=(20, 4.2 * len(args.envs)), squeeze=False)
    for i, env in enumerate(args.envs):
        runs = {}
        for row in args.rows:
            seed_rows = [c for s in args.seed_list
                         if (c := curve_rows(seed_dir(args, env, row, s)))]
            if seed_rows:
                runs[variants.label(effective_config(env, row, args))] = seed_rows
        for j, (axis, kind) in enumerate(panels):
            ax, field = axes[i][j], CURVE[kind]
            top = max([r[axis] for rs in runs.values() for rows in rs for r in rows] + [1.0])
            xs = np.linspace(0.0, top, 101)
            for name, seed_rows in runs.items():
                if axis == "env_steps" and not has_env_steps(seed_rows):
                    ax.axhline(final_score(seed_rows, field) or np.nan, ls="--", lw=1, label=f"{name} (no env steps)",
                               color=f"C{list(runs).index(name) % 10}")
                    continue
                ys = []
                for rows in seed_rows:
                    x = np.array([r[axis] for r in rows], float)
                    y = np.array([np.nan if r[field] is None else r[field] for r in rows], float)
                    k = np.searchsorted(x, xs, side="right") - 1
                    ys.append(np.where((k >= 0) & (xs <= x[-1]), y[np.clip(k, 0, None)], np.nan))
                ys = np.array(ys)
                with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
                    __import__("warnings").simplefilter("ignore", RuntimeWarning)
                    mean, lo, hi = np.nanmean(ys, 0), np.nanmin(ys, 0), np.nanmax(ys, 0)
                color = f"C{list(runs).index(name) % 10}"
                ax.plot(xs, mean, color=color, lw=1.2, label=f"{name} (n={len(seed_rows)})")
                ax.fill_between(xs, lo, hi, color=color, alpha=0.15, linewidth=0)
            ax.axhline(TARGET, color="k", lw=0.6, ls=":")
            ax.set_xlabel("env steps" if axis == "env_steps" else "wall clock s (compile included)")
            ax.set_title(f"{env}: normalized return ({kind.replace('_', ' ')})", fontsize=9)
            ax.grid(alpha=0.3)
            if j == 0 and runs:
                ax.legend(fontsize=6)
    fig.suptitle("Table II runs: mean over seeds, band = min-max", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------------- the CLI
def parse_args(argv=None) -> argparse.Namespace:
    """The options; everything after a bare `--` is kept as extra CLI flags (args.extra). args.preset stays None
    (the CLI's choice for this machine) until resolve_preset."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cut = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated envs (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per row")
    p.add_argument("--only", default="", help=f"comma-separated row keys ({', '.join(BY_KEY)}) or algos (all "
                   "their rows); default: all")
    p.add_argument("--quick", action="store_true", help="smoke run: --preset tiny")
    p.add_argument("--preset", choices=("cpu", "gpu", "paper", "ours", "tiny"), default=None,
                   help="every run's --preset (default: tiny with --quick, else the CLI's choice on this machine)")
    p.add_argument("--iterations", type=int, default=None, help="--train.iterations N for every run that collects "
                   "env steps (BC keeps its preset's gradient steps)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="--train.max-minutes M for every run: the equal wall-clock budget")
    p.add_argument("--parallel", type=int, default=1, help="CLI processes at a time (default 1)")
    p.add_argument("--sweep", action="store_true", help="run each row whose algorithm sweeps (mairl_jax.sweep) as "
                   "one program of all its seeds (seed S in RUNS/ENV/NAME-RI/base/seed_S)")
    p.add_argument("--reuse", action="store_true", help="read back runs whose summary.json exists and whose "
                   "config.json matches their command, instead of rerunning them")
    p.add_argument("--step-budget", type=float, default=None, help="the equal env-step budget (default: the env "
                   "steps every run with env interaction reached)")
    p.add_argument("--wall-budget", type=float, default=None, help="the equal wall-clock budget in s (default: 60 x "
                   "--max-minutes, else the wall clock every run with env interaction reached)")
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "table2"))
    p.add_argument("--out", default=str(RESULTS / "table2.json"))
    p.add_argument("--plot-only", action="store_true", help="only redraw the learning-curve figure from --runs-dir")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    args = p.parse_args(argv[:cut])
    args.extra = argv[cut + 1:]
    args.argv = argv
    args.envs = [e for e in args.envs.split(",") if e]
    only = [a for a in args.only.split(",") if a]
    algos = {r.algo for r in ROWS}
    if set(args.envs) - set(ENVS) or not args.envs:
        p.error(f"--envs: choose from {', '.join(ENVS)}")
    bad = [a for a in only if a not in BY_KEY and a not in algos]
    if bad:
        p.error(f"--only: unknown {', '.join(bad)} (rows: {', '.join(BY_KEY)}; algos: {', '.join(sorted(algos))})")
    if args.quick and args.preset not in (None, "tiny"):
        p.error("--quick is --preset tiny")
    if args.parallel < 1:
        p.error("--parallel: at least 1")
    args.rows = [r for r in ROWS if not only or r.key in only or r.algo in only]
    args.seed_list = list(range(args.seeds))
    args.runs_dir = Path(args.runs_dir).resolve()
    args.preset = "tiny" if args.quick else args.preset
    args.device = None
    return args


def resolve_preset(args) -> None:
    """Sets args.device (probe_device) and, where unset, args.preset to the CLI's choice for this machine."""
    probe = probe_device()
    args.device = probe["device"]
    if args.preset is None:
        args.preset = "cpu" if probe["backend"] == "cpu" else "gpu"


def write_outputs(records: list[dict], efficiency: dict, env_budgets: dict, args) -> str:
    """Writes the json, the markdown and the figure; returns the markdown."""
    meta = {"envs": args.envs, "seeds": args.seed_list, "quick": args.quick, "preset": args.preset,
            "commit": git_commit(), "device": args.device, "target": TARGET,
            "command": shlex.join(["python", "-m", "experiments.table2_mujoco", *args.argv]),
            "statistics": "mean, 95% percentile bootstrap CI of the mean over seeds (numpy default_rng(0), 10000 "
                          "resamples), IQM over seeds (trim 25% each end)"}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**meta, "budgets": env_budgets, "sample_efficiency": efficiency, "records": records},
                              indent=2) + "\n")
    draw(args, out.with_suffix(".png"))
    table = markdown(records, efficiency, env_budgets, meta)
    out.with_suffix(".md").write_text(table)
    return table


def main(argv=None) -> int:
    """Entry point; returns 0, or 1 if any run failed."""
    parent_on_cpu()  # labels and --reuse parse configs here; the accelerator stays free for the runs
    args = parse_args(argv)
    if args.plot_only:
        args.preset = args.preset or "cpu"  # labels only; the curves come from the run dirs
        print(draw(args, Path(args.out).with_suffix(".png")))
        return 0
    if not args.dry_run or args.preset is None:  # a dry run with --preset needs no device
        resolve_preset(args)
    for line in preflight(args):
        print(line, file=sys.stderr)
    if args.dry_run:
        print("\n".join(shlex.join(job[-1]) for job in plan(args)))
        return 0
    results = run_all(args)
    records, efficiency, env_budgets = build_records(args, results)
    print(write_outputs(records, efficiency, env_budgets, args))
    n_failed = sum(len(r.get("failed", [])) for r in records)
    if n_failed:
        print(f"{n_failed} run(s) failed: see `failed` in {args.out}", file=sys.stderr)
    return 1 if n_failed else 0


if __name__ == "__main__":
    sys.exit(main())
