"""experiments.table2_mujoco and experiments.tables: statistics against hand-computed values, the plan and its row
labels, the sample-efficiency verdict from synthetic metrics rows, the table assembled from synthetic runs
(--reuse), --dry-run, and one --quick run of BC."""
import dataclasses
import json
import shlex

import numpy as np
import pytest

from experiments import table2_mujoco as t2
from experiments import tables


def _flag(cmd, name):
    return cmd[cmd.index(name) + 1]


# ------------------------------------------------------------------------------------------------- statistics
def test_iqm_hand_computed():
    assert tables.iqm([5.0, 1.0, 3.0, 100.0, 2.0]) == pytest.approx(10.0 / 3.0)  # cut 1 each end: 2, 3, 5
    assert tables.iqm([4.0, 1.0, 3.0, 2.0]) == pytest.approx(2.5)  # 2, 3
    assert tables.iqm(range(1, 9)) == pytest.approx(4.5)  # cut 2 each end: 3..6
    assert tables.iqm([4.0, 8.0]) == pytest.approx(6.0) and tables.iqm([7.0]) == 7.0  # n < 4: the mean
    assert tables.iqm([]) is None and tables.iqm([None, 2.0]) == 2.0


def test_bootstrap_ci_hand_computed():
    assert tables.bootstrap_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)
    # two values: resample means 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4 -> 2.5th pct 0, 97.5th pct 1
    assert tables.bootstrap_ci([0.0, 1.0]) == (0.0, 1.0)
    # one 10 among five 0s: mean = 2 K, K ~ Binomial(5, 0.2); P(K = 0) = 0.328 > 0.025 and
    # P(K <= 2) = 0.942 < 0.975 < P(K <= 3) = 0.993, so the CI is [0, 6]
    assert tables.bootstrap_ci([0.0, 0.0, 0.0, 0.0, 10.0]) == (0.0, 6.0)
    x = [0.1, 0.5, 0.4, 0.9, 0.7]
    assert tables.bootstrap_ci(x) == tables.bootstrap_ci(list(x))  # fixed seed: reproducible
    lo, hi = tables.bootstrap_ci(x)
    assert lo < np.mean(x) < hi and min(x) <= lo and hi <= max(x)
    assert tables.bootstrap_ci([]) is None
    s = tables.seed_stats([1.0, None, 3.0])
    assert s == {"mean": 2.0, "std": 1.0, "ci95": [1.0, 3.0], "iqm": 2.0, "n": 2}
    assert tables.fmt_ci(s) == "2.00 [1.00, 3.00]" and tables.seed_stats([None]) is None


# ------------------------------------------------------------------------------------------- plan and labels
def test_row_labels_and_flags():
    from mairl_jax import cli, variants

    args = t2.parse_args(["--preset", "cpu", "--envs", "halfcheetah"])
    labels = {row.key: t2.row_label("halfcheetah", row, args)[0] for row in args.rows}
    assert labels == {"bc": "BC", "gail": "GAIL", "gan_gcl": "GAN_GCL", "airl_s": "AIRL(s)", "airl_sa": "AIRL(s,a)",
                      "mgail": "MGAIL", "mairl_s": "MAIRL(s)", "mairl_sa": "MAIRL(s,a)",
                      "mairl_ours": "MAIRL(s,a) + D-weighted BC (w=1)",
                      "mairl_control": "MAIRL(s,a) + D-weighted BC (w=1), D frozen at init (control)"}
    base = ["--env", "halfcheetah", "--algo", "mairl", "--reward-input", "s,a", "--preset", "cpu"]
    for key in ("mairl_s", "mairl_sa"):  # the paper's generator: no expert term, nothing label names
        cfg = t2.effective_config("halfcheetah", t2.BY_KEY[key], args)
        assert cfg.policy.expert_term_weight == 0 and cfg.policy.bc_weight == 0 and cfg.critic.kind == "none"
        default = cli.parse([*base[:5], t2.BY_KEY[key].reward_input, *base[6:]])
        strip = lambda c: dataclasses.replace(c, run_dir=None, seed=0, force_new=False)
        assert strip(cfg) == strip(variants.with_paper_generator(default))
        assert "policy.expert_term_weight" not in variants.deviations(cfg)
    ours = t2.effective_config("halfcheetah", t2.BY_KEY["mairl_ours"], args)
    assert ours.policy.expert_term_weight == 1 and ours.preset == "cpu" and ours.disc.lr > 0
    control = t2.effective_config("halfcheetah", t2.BY_KEY["mairl_control"], args)
    assert control.disc.lr == 0 and dataclasses.replace(control, disc=ours.disc) == ours
    cmd = [j[-1] for j in t2.plan(args) if j[1].key == "mairl_control"][0]
    assert _flag(cmd, "--disc.lr") == "0" and _flag(cmd, "--preset") == "cpu" and "--policy.expert-term-weight" not in cmd
    assert "D frozen at init" in t2.row_label("halfcheetah", t2.BY_KEY["mairl_control"], args)[1]


def test_dry_run_prints_every_command(capsys, tmp_path):
    code = t2.main(["--dry-run", "--seeds", "3", "--quick", "--iterations", "6", "--max-minutes", "2.5",
                    "--runs-dir", str(tmp_path), "--", "--demos", "/tmp/d.npz", "--train.eval-episodes", "2"])
    assert code == 0
    cmds = [shlex.split(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert len(cmds) == 2 * len(t2.ROWS) * 3
    seen = {(_flag(c, "--env"), c[c.index("--run-dir") + 1].split("/")[-1]) for c in cmds}
    assert len(seen) == len(cmds)  # every (env, row, seed) its own run dir
    for c in cmds:
        assert c[1:3] == ["-m", "mairl_jax.cli"] and "--force-new" in c and _flag(c, "--preset") == "tiny"
        bc = _flag(c, "--algo") == "bc"  # BC's iterations are gradient steps: --iterations leaves them
        assert ("--train.iterations" in c) != bc and _flag(c, "--train.max-minutes") == "2.5"
        assert bc or _flag(c, "--train.iterations") == "6"
        assert c[-4:] == ["--demos", "/tmp/d.npz", "--train.eval-episodes", "2"]
    rows = [(_flag(c, "--algo"), _flag(c, "--reward-input"), c[c.index("--run-dir") + 1]) for c in cmds]
    assert ("mairl", "s,a", str(tmp_path / "ant" / "mairl_control-sa-s2")) in rows
    assert ("airl", "s,a", str(tmp_path / "halfcheetah" / "airl-sa-s0")) in rows


def test_dry_run_warns_of_a_refused_row(capsys, monkeypatch):
    from mairl_jax import validate

    def check(cfg):
        if cfg.algo == "gail":
            raise ValueError("--disc.foo 1: no")
    monkeypatch.setattr(validate, "check_config", check)
    assert t2.main(["--dry-run", "--envs", "ant", "--only", "gail,bc", "--seeds", "2", "--preset", "cpu"]) == 0
    out = capsys.readouterr()
    assert out.err.strip() == "warning: ant gail: the CLI refuses this row's config: --disc.foo 1: no"
    assert len(out.out.strip().splitlines()) == 4


def test_dry_run_only_and_refusals(capsys):
    assert t2.main(["--dry-run", "--envs", "ant", "--only", "gail,mairl", "--seeds", "1", "--preset", "gpu"]) == 0
    cmds = [shlex.split(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [c[c.index("--run-dir") + 1].split("/")[-1] for c in cmds] == [
        "gail-s-s0", "mairl-s-s0", "mairl-sa-s0", "mairl_ours-sa-s0", "mairl_control-sa-s0"]
    assert all(_flag(c, "--preset") == "gpu" and "--train.max-minutes" not in c for c in cmds)
    for bad in (["--envs", "gridworld"], ["--only", "maxent_irl"], ["--quick", "--preset", "cpu"], ["--parallel", "0"]):
        with pytest.raises(SystemExit):
            t2.parse_args(bad)
    tpl = t2.template("ant", t2.BY_KEY["airl_sa"], t2.parse_args(["--quick", "--runs-dir", str(t2.ROOT / "runs" / "t")]))
    assert tpl.startswith("python -m mairl_jax.cli --env ant --algo airl --reward-input s,a --seed '{seed}'")
    assert "runs/t/ant/airl-sa-s{seed}" in tpl and tpl.endswith("--preset tiny")


# ------------------------------------------------------------------------------------------- sample efficiency
def _rows(steps, values, actions=None, wall=10.0):
    actions = values if actions is None else actions
    return [{"env_steps": s, "wall_s": wall * (i + 1), "normalized_return": v, "normalized_return_mean_action": a}
            for i, (s, v, a) in enumerate(zip(steps, values, actions))]


LABELS = {"mairl_sa": "MAIRL(s,a)", "airl_sa": "AIRL(s,a)", "gail": "GAIL", "mairl_ours": "MAIRL(s,a) + x"}


def test_first_reach_mean_over_seeds():
    seeds = [_rows([100, 200, 300], [0.5, 0.7, 0.9]), _rows([100, 200, 300], [0.7, 0.9, 0.9], wall=20.0)]
    r = t2.first_reach(seeds, "normalized_return")
    assert r == {"reached": True, "env_steps": 200, "wall_s": 40.0, "value": pytest.approx(0.8), "horizon": 300}
    # another schedule: seed 2 evaluates at 150 / 250; at 200 its value is still the one at 150
    seeds = [_rows([100, 200, 300], [0.5, 0.9, 0.9]), _rows([150, 250], [0.6, 0.9])]
    r = t2.first_reach(seeds, "normalized_return")
    assert r["env_steps"] == 250 and r["horizon"] == 250  # at 200: (0.9 + 0.6) / 2 = 0.75
    never = t2.first_reach([_rows([100, 200], [0.1, 0.79])], "normalized_return")
    assert never == {"reached": False, "env_steps": None, "wall_s": None, "value": pytest.approx(0.79),
                     "horizon": 200}
    assert t2.first_reach([], "normalized_return")["reached"] is False
    assert t2.at_budget(seeds[0], "normalized_return", "env_steps", 250) == 0.9
    assert t2.at_budget(seeds[0], "normalized_return", "wall_s", 5.0) is None


def test_sample_efficiency_verdicts():
    fast, slow = _rows([100, 200, 300], [0.5, 0.85, 0.9]), _rows([100, 200, 300, 400], [0.2, 0.4, 0.6, 0.81])
    never = _rows([100, 200, 300, 400], [0.2, 0.3, 0.3, 0.3])
    # true: MAIRL at 200, AIRL at 400, GAIL never (over 400 >= 200 env steps); mean action: MAIRL never
    out = t2.sample_efficiency({"mairl_sa": [fast], "airl_sa": [slow], "gail": [never]}, LABELS)
    v = out["verdict"]
    assert v["claim"] == "MAIRL(s,a) reaches 0.8 in fewer env steps than AIRL(s,a) and GAIL"
    assert v["sampled"] == "true" and v["sampled_final"]["not_lower"] is True
    assert out["methods"]["airl_sa"]["sampled"]["env_steps"] == 400 and out["methods"]["gail"]["sampled"]["reached"] is False
    out = t2.sample_efficiency({"mairl_sa": [_rows([100, 200], [0.9, 0.9], [0.1, 0.2])], "airl_sa": [slow],
                                "gail": [never]}, LABELS)
    assert out["verdict"]["sampled"] == "true" and out["verdict"]["mean_action"] == "not reached"
    # false: GAIL reaches 0.8 at the same env steps as MAIRL; its final score is higher too
    out = t2.sample_efficiency({"mairl_sa": [fast], "airl_sa": [slow], "gail": [_rows([100, 200], [0.3, 0.95])]},
                               LABELS)
    assert out["verdict"]["sampled"] == "false" and "GAIL reaches it at 200 env steps, MAIRL(s,a) at 200" in out["verdict"]["sampled_why"]
    assert out["verdict"]["sampled_final"] == {"mine": 0.9, "theirs": {"AIRL(s,a)": 0.81, "GAIL": 0.95},
                                               "not_lower": False}
    # not reached: MAIRL never gets there
    out = t2.sample_efficiency({"mairl_sa": [never], "airl_sa": [slow], "gail": [fast]}, LABELS)
    assert out["verdict"]["sampled"] == "not reached" and out["verdict"]["mean_action"] == "not reached"
    # undetermined: AIRL stopped at 100 env steps (before MAIRL's 200) without reaching it; GAIL missing
    out = t2.sample_efficiency({"mairl_sa": [fast], "airl_sa": [_rows([100], [0.1])]}, LABELS)
    assert out["verdict"]["sampled"] == "undetermined" and out["verdict"]["sampled_final"]["not_lower"] is None
    # a mean over seeds: one fast seed and one slow seed reach 0.8 together only at 300
    out = t2.sample_efficiency({"mairl_ours": [fast, _rows([100, 200, 300], [0.1, 0.5, 0.8])], "airl_sa": [slow],
                                "gail": [never]}, LABELS)
    assert out["verdict"] is None and out["verdicts"]["mairl_ours"]["sampled"] == "true"
    assert out["methods"]["mairl_ours"]["sampled"]["env_steps"] == 300


# ------------------------------------------------------------------------------------ the table from runs (--reuse)
def _fake_run(rdir, cfg, scale, steps=(800, 1600, 2400)):
    from mairl_jax.store.rundir import run_record

    rdir.mkdir(parents=True, exist_ok=True)
    (rdir / "config.json").write_text(json.dumps(run_record(cfg)))
    bc = cfg.algo == "bc"
    steps = [0, 0, 0] if bc else list(steps)
    ret = lambda x: -100.0 + 1100.0 * x  # normalized x: random -100, expert 1000
    norms = [scale * f for f in (0.3, 0.6, 1.0)]
    rows = [{"iteration": 10 * (i + 1), "env_steps": s, "wall_s": 30.0 * (i + 1), "return_mean": ret(n),
             "return_mean_action": ret(min(1.0, n + 0.1)), "disc_loss": 0.5} for i, (s, n) in enumerate(zip(steps, norms))]
    rows.insert(1, {"iteration": 15, "env_steps": steps[0], "wall_s": 40.0, "disc_loss": 0.4})  # not evaluated
    (rdir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (rdir / "summary.json").write_text(json.dumps({
        "env": cfg.env, "algo": cfg.algo, "seed": cfg.seed, "iterations": 30, "env_steps": steps[-1], "wall_s": 90.0,
        "return_mean": ret(norms[-1]), "return_mean_action": ret(min(1.0, norms[-1] + 0.1)), "expert_return": 1000.0,
        "random_return": -100.0, "normalized_return": norms[-1], "normalized_return_mean_action": min(1.0, norms[-1] + 0.1),
        "state_digest": "d", "demos_digest": "e"}))
    (rdir / t2.PROVENANCE).write_text(json.dumps({"device": "gpu: FAKE H100", "commit": "feedbeef00", "command": "x"}))


def test_reuse_assembles_the_table_from_runs_made_elsewhere(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(t2, "probe_device", lambda: {"backend": "cpu", "device": "cpu: test"})
    monkeypatch.setattr(t2, "run_many", lambda *a, **k: pytest.fail("--reuse reran a finished run"))
    runs, out = tmp_path / "runs", tmp_path / "out" / "table2.json"
    argv = ["--envs", "halfcheetah", "--seeds", "2", "--only", "bc,gail,airl_sa,mairl_sa,mairl_ours,mairl_control",
            "--preset", "gpu", "--reuse", "--runs-dir", str(runs), "--out", str(out)]
    args = t2.parse_args(argv)
    scale = {"bc": 0.8, "gail": 0.6, "airl_sa": 0.85, "mairl_sa": 0.95, "mairl_ours": 1.0, "mairl_control": 0.5}
    for env, row, seeds, rdirs, _ in t2.plan(args):
        for seed, rdir in zip(seeds, rdirs):
            cfg = t2.effective_config(env, row, args, seed, str(rdir))
            _fake_run(rdir, cfg, scale[row.key] - 0.05 * seed)
    stale = t2.run_dir(runs, "halfcheetah", "gail", "s", 1)  # another config: not reused, so it would be rerun
    assert t2.reusable("halfcheetah", t2.BY_KEY["gail"], 1, stale, args)
    assert not t2.reusable("halfcheetah", t2.BY_KEY["gail"], 1, stale, t2.parse_args([*argv, "--iterations", "7"]))
    assert t2.main(argv) == 0
    doc = json.loads(out.read_text())
    md = out.with_suffix(".md").read_text()
    assert out.with_suffix(".png").stat().st_size > 0
    rec = {r["key"]: r for r in doc["records"]}
    assert set(rec) == {"expert", "random", *scale}
    assert doc["budgets"]["halfcheetah"]["env_steps"] == 2400 and doc["budgets"]["halfcheetah"]["wall_s"] == 90.0
    ours = rec["mairl_ours"]
    assert ours["method"] == "MAIRL(s,a) + D-weighted BC (w=1)" and ours["preset"] == "gpu"
    assert ours["device"] == "gpu: FAKE H100" and ours["reused"] == [True, True]
    assert ours["final"]["normalized_return"]["mean"] == pytest.approx(0.975)
    assert ours["final"]["normalized_return"]["ci95"] == [pytest.approx(0.95), pytest.approx(1.0)]
    assert ours["at_env_steps"]["normalized_return"]["mean"] == pytest.approx(0.975)
    assert ours["curves"]["0"]["env_steps"] == [800, 1600, 2400]
    assert rec["mairl_sa"]["method"] == "MAIRL(s,a)" and "--policy.expert-term-weight 0" in rec["mairl_sa"]["command"]
    assert rec["mairl_control"]["method"].endswith("D frozen at init (control)")
    assert "--disc.lr 0" in rec["mairl_control"]["command"]
    assert rec["expert"]["final"]["normalized_return_mean_action"]["mean"] == 1.0
    # sample efficiency: MAIRL(s,a) 0.95/0.9 -> 0.6 x 0.925 < 0.8 at 1600, reaches at 2400; AIRL(s,a) 0.825 at 2400
    eff = doc["sample_efficiency"]["halfcheetah"]
    assert eff["methods"]["mairl_sa"]["sampled"]["env_steps"] == 2400
    assert eff["verdict"]["sampled"] == "false"  # AIRL(s,a) reaches 0.8 at 2400 as well
    assert eff["verdicts"]["mairl_ours"]["sampled"] == "false"
    assert eff["methods"]["bc"]["mean_action"]["env_steps"] == 0  # BC: no env steps
    for text in ("| MAIRL(s,a) + D-weighted BC (w=1) | gpu | gpu: FAKE H100 | 0.97 [0.95, 1.00] | 0.97 |",
                 "MAIRL(s,a) + D-weighted BC (w=1), D frozen at init (control)", "### At an equal env-step budget: "
                 "2,400 env steps", "### At an equal wall-clock budget: 90 s",
                 "**MAIRL(s,a) reaches 0.8 in fewer env steps than AIRL(s,a) and GAIL**: sampled policy **false**",
                 "  - final score not lower (sampled, last evaluation): **true** (0.92 vs AIRL(s,a) 0.82, GAIL 0.57)",
                 "| expert | - | - | n/a | n/a | 1.00 | - |", "- MAIRL(s,a) (`mairl_sa`): `python -m mairl_jax.cli"):
        assert text in md, text
    assert "reused" in capsys.readouterr().out
    redraw = tmp_path / "redraw" / "table2.json"  # --plot-only: the figure alone, from the run dirs
    assert t2.main([*argv, "--plot-only", "--out", str(redraw)]) == 0
    assert [p.name for p in redraw.parent.iterdir()] == ["table2.png"]


# ------------------------------------------------------------------------------------------ one real quick run
def test_quick_bc_run(tmp_path):
    """--quick (tiny preset) BC on halfcheetah, 1 seed, shortened to 100 gradient steps (one chunk; --iterations
    would leave BC's own count)."""
    out = tmp_path / "out" / "table2.json"
    code = t2.main(["--quick", "--envs", "halfcheetah", "--only", "bc", "--seeds", "1", "--runs-dir",
                    str(tmp_path / "runs"), "--out", str(out), "--", "--train.iterations", "100",
                    "--train.iters-per-chunk", "100"])
    assert code == 0, out
    doc = json.loads(out.read_text())
    bc = [r for r in doc["records"] if r["key"] == "bc"][0]
    assert bc["seeds"] == [0] and bc["preset"] == "tiny" and bc["device"].startswith("cpu")
    assert bc["final"]["normalized_return"]["n"] == 1 and bc["curves"]["0"]["env_steps"][-1] == 0
    prov = json.loads((t2.run_dir(tmp_path / "runs", "halfcheetah", "bc", "s", 0) / t2.PROVENANCE).read_text())
    assert prov["device"] == bc["device"] and "--preset tiny" in prov["command"]
    assert "QUICK" in out.with_suffix(".md").read_text()  # no wall-clock assert (tests/test_no_timing.py)


def test_sweep_rows_run_as_one_program_of_all_seeds(tmp_path, monkeypatch):
    """--sweep: a sweepable row is one `mairl_jax.sweep` job for all its seeds (seed S in NAME-RI/base/seed_S),
    BC stays one CLI run per seed and keeps its gradient steps under --iterations; --reuse reads the seed dirs."""
    argv = ["--envs", "ant", "--only", "bc,airl_sa,mairl_sa", "--seeds", "3", "--preset", "gpu", "--sweep",
            "--iterations", "40", "--runs-dir", str(tmp_path)]
    args = t2.parse_args(argv)
    jobs = {(j[1].key, tuple(j[2])): j for j in t2.plan(args)}
    assert set(jobs) == {("bc", (0,)), ("bc", (1,)), ("bc", (2,)), ("airl_sa", (0, 1, 2)), ("mairl_sa", (0, 1, 2))}
    _, _, seeds, rdirs, cmd = jobs[("mairl_sa", (0, 1, 2))]
    assert cmd[1:5] == ["-m", "mairl_jax.sweep", "--seeds", "3"] and "--seed" not in cmd
    assert _flag(cmd, "--run-dir") == str(tmp_path / "ant" / "mairl-sa") and _flag(cmd, "--train.iterations") == "40"
    assert rdirs == [tmp_path / "ant" / "mairl-sa" / "base" / f"seed_{s}" for s in seeds]
    bc_cmd = jobs[("bc", (1,))][-1]
    assert bc_cmd[1:3] == ["-m", "mairl_jax.cli"] and "--train.iterations" not in bc_cmd
    # the sweep's seed config equals the CLI's for that seed: what --reuse compares
    from mairl_jax.sweep import command as sweep

    sweep_args = sweep.parse_args(cmd[3:])
    point = sweep.point_config(sweep_args, sweep.GridPoint())
    cli = t2.effective_config("ant", t2.BY_KEY["mairl_sa"], args, 2, str(rdirs[2]))
    assert dataclasses.replace(point, seed=2, run_dir=str(rdirs[2])) == cli
    monkeypatch.setattr(t2, "run_many", lambda *a, **k: pytest.fail("--reuse reran a finished run"))
    for env, row, seeds, rdirs, _ in t2.plan(args):
        for seed, rdir in zip(seeds, rdirs):
            _fake_run(rdir, t2.effective_config(env, row, args, seed, str(rdir)), 0.5)
    args.reuse = True
    results = t2.run_all(args)
    assert sorted(results) == sorted(("ant", k, s) for k in ("bc", "airl_sa", "mairl_sa") for s in range(3))
    assert all(r[3] for r in results.values())  # every seed reused


def test_children_get_the_environment_the_parent_had(monkeypatch):
    """parent_on_cpu puts this process's JAX on the CPU; the runs' environment is what it was before."""
    monkeypatch.setattr(tables, "_CHILD_ENV", {"JAX_PLATFORMS": None})
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    env = tables.child_env()
    assert "JAX_PLATFORMS" not in env and str(tables.ROOT) in env["PYTHONPATH"]
    monkeypatch.setattr(tables, "_CHILD_ENV", {"JAX_PLATFORMS": "cuda"})
    assert tables.child_env()["JAX_PLATFORMS"] == "cuda"
    tables.parent_on_cpu()  # jax is imported in this process: nothing changes
    assert tables._CHILD_ENV == {"JAX_PLATFORMS": "cuda"}


def test_budgets():
    runs = {"bc": [_rows([0, 0], [0.5, 0.6], wall=1.0)], "airl_sa": [_rows([100, 200, 300], [0.1, 0.2, 0.3], wall=50.0)],
            "gail": [_rows([100, 250], [0.1, 0.2], wall=40.0), _rows([100, 200], [0.1, 0.2], wall=30.0)]}
    args = t2.parse_args(["--envs", "ant"])
    b = t2.budgets(runs, args)  # BC (no env steps) sets neither budget
    assert (b["env_steps"], b["wall_s"]) == (200, 60.0) and "every run with env interaction" in b["env_steps_from"]
    b = t2.budgets(runs, t2.parse_args(["--max-minutes", "2", "--step-budget", "150"]))
    assert (b["env_steps"], b["wall_s"], b["env_steps_from"]) == (150, 120.0, "--step-budget")
    assert t2.budgets(runs, t2.parse_args(["--max-minutes", "2", "--wall-budget", "7"]))["wall_s"] == 7
