"""experiments.table2_mujoco without training: the command plan (dry run), aggregation, expert rows, markdown."""
import json
import shlex

import numpy as np
import pytest

from experiments import table2_mujoco as t2


def _flag(cmd, name):
    return cmd[cmd.index(name) + 1]


def test_dry_run_lists_every_env_method_seed(capsys, tmp_path):
    code = t2.main(["--dry-run", "--seeds", "3", "--quick", "--iterations", "6", "--runs-dir", str(tmp_path),
                    "--", "--demos", "/tmp/d.npz", "--train.eval_episodes", "2"])
    assert code == 0
    cmds = [shlex.split(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert len(cmds) == 2 * 8 * 3
    seen = {(_flag(c, "--env"), _flag(c, "--algo"), _flag(c, "--reward-input"), int(_flag(c, "--seed"))) for c in cmds}
    assert seen == {(e, a, r, s) for e in ("halfcheetah", "ant") for a, r in t2.METHODS for s in range(3)}
    assert not {a for _, a, _, _ in seen} & {"maxent_irl", "lp_irl"}
    for c in cmds:
        assert c[1:3] == ["-m", "mairl_jax.cli"] and "--force-new" in c
        assert _flag(c, "--preset") == "tiny" and _flag(c, "--train.iterations") == "6"
        assert c[-4:] == ["--demos", "/tmp/d.npz", "--train.eval_episodes", "2"]
        ri = _flag(c, "--reward-input").replace(",", "")
        expect = tmp_path / _flag(c, "--env") / f"{_flag(c, '--algo')}-{ri}-s{_flag(c, '--seed')}"
        assert _flag(c, "--run-dir") == str(expect)


def test_dry_run_default_and_only(capsys):
    assert t2.main(["--dry-run", "--envs", "ant", "--only", "gail,mairl", "--seeds", "1"]) == 0
    cmds = [shlex.split(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [(_flag(c, "--algo"), _flag(c, "--reward-input")) for c in cmds] == [("mairl", "s,a"), ("mairl", "s"),
                                                                              ("gail", "s")]
    assert all(_flag(c, "--env") == "ant" for c in cmds)
    assert not any("--preset" in c or "--train.iterations" in c for c in cmds)


def test_bad_env_or_method_is_refused():
    with pytest.raises(SystemExit):
        t2.parse_args(["--envs", "gridworld"])
    with pytest.raises(SystemExit):
        t2.parse_args(["--only", "maxent_irl"])


def test_template_has_seed_placeholder():
    args = t2.parse_args(["--quick", "--runs-dir", str(t2.ROOT / "runs" / "t2"), "--", "--demos", "x.npz"])
    tpl = t2.template("halfcheetah", "airl", "s,a", args)
    assert tpl.startswith("python -m mairl_jax.cli --env halfcheetah --algo airl --reward-input s,a --seed")
    assert "runs/t2/halfcheetah/airl-sa-s{seed}" in tpl and tpl.endswith("--preset tiny --demos x.npz")


def _summary(seed, norm, ret):
    return {"seed": seed, "normalized_return": norm, "normalized_return_mean_action": norm + 0.1, "return_mean": ret,
            "return_mean_action": ret + 100.0, "wall_s": 10.0 * (seed + 1), "env_steps": 4096,
            "state_digest": f"d{seed}", "reward_pearson": None}


def test_aggregate_with_a_failed_seed():
    failed = [{"seed": 1, "returncode": 2, "stderr_tail": ["boom", "error: no demonstrations"]}]
    rec = t2.aggregate("ant", "mairl", "s,a", [_summary(0, 0.5, 1000.0), _summary(2, 0.7, 1400.0)], [0, 2],
                       "cmd {seed}", failed)
    assert rec["env"] == "ant" and rec["method"] == "mairl(s,a)" and rec["seeds"] == [0, 2]
    assert rec["normalized_return"] == {"mean": pytest.approx(0.6), "std": pytest.approx(0.1)}
    assert rec["return_mean_action"] == {"mean": pytest.approx(1300.0), "std": pytest.approx(200.0)}
    assert rec["wall_s"]["mean"] == pytest.approx(20.0) and rec["env_steps"] == {"mean": 4096.0, "std": 0.0}
    assert "reward_pearson" not in rec and "reward_epic" not in rec
    assert rec["per_seed"]["normalized_return"] == [0.5, 0.7] and rec["per_seed"]["state_digest"] == ["d0", "d2"]
    assert rec["failed"] == failed and rec["command"] == "cmd {seed}"


def test_aggregate_all_failed_is_na():
    rec = t2.aggregate("halfcheetah", "bc", "s", [], [], "c", [{"seed": 0, "returncode": 1, "stderr_tail": []}])
    assert all(rec[k] is None for k in t2.STATS) and rec["method"] == "bc"
    assert "| bc (0/1 seeds) | n/a | n/a | n/a | n/a | n/a | n/a |" == t2._row(rec)


def test_expert_record_from_meta_and_missing(tmp_path):
    meta = {"expert_return": {"mean": 5000.0, "std": 100.0}, "random_return": {"mean": -300.0, "std": 50.0}}
    (tmp_path / "halfcheetah_meta.json").write_text(json.dumps(meta))
    rec = t2.expert_record("halfcheetah", tmp_path)
    assert rec["return_mean_action"] == {"mean": 5000.0, "std": 100.0} and rec["return_mean"] is None
    assert rec["normalized_return_mean_action"]["mean"] == 1.0
    assert rec["normalized_return_mean_action"]["std"] == pytest.approx(100.0 / 5300.0)
    assert rec["random_return"]["mean"] == -300.0
    missing = t2.expert_record("ant", tmp_path)
    assert all(missing[k] is None for k in t2.STATS) and "ant_meta.json missing" in missing["note"]
    assert t2._row(missing) == "| expert | n/a | n/a | n/a | n/a | n/a | n/a |"


def test_markdown_tables_rows_and_notes(tmp_path):
    (tmp_path / "ant_meta.json").write_text(json.dumps(
        {"expert_return": {"mean": 4000.0, "std": 10.0}, "random_return": {"mean": -100.0, "std": 5.0}}))
    failed = [{"seed": 1, "returncode": 3, "stderr_tail": ["error: halted at iteration 4"]}]
    records = [t2.expert_record("halfcheetah", tmp_path),
               t2.aggregate("halfcheetah", "gail", "s", [_summary(0, 0.25, 1234.5)], [0], "c", failed),
               t2.expert_record("ant", tmp_path),
               t2.aggregate("ant", "airl", "s", [_summary(0, 0.5, 10.0), _summary(1, 0.5, 20.0)], [0, 1], "c")]
    meta = {"envs": ["halfcheetah", "ant"], "seeds": [0, 1], "quick": True, "commit": "abcdef0123456789",
            "device": "cpu: test"}
    md = t2.markdown(records, meta)
    hc, ant = md.split("\nant (brax mjx)")
    assert hc.startswith("halfcheetah (brax mjx), seeds [0, 1], commit abcdef0123, cpu: test — QUICK")
    header = ("| method | return | return (mean action) | normalized return | normalized return (mean action) "
              "| wall s | env steps |")
    assert md.count(header) == 2
    assert "| expert | n/a | n/a | n/a | n/a | n/a | n/a |" in hc and "halfcheetah_meta.json missing" in hc
    assert "| gail (1/2 seeds) | 1234.5 ± 0.0 | 1334.5 ± 0.0 | 0.25 ± 0.00 | 0.35 ± 0.00 | 10 ± 0 | 4096 |" in hc
    assert "- FAILED: gail seed 1 (exit 3): error: halted at iteration 4" in hc
    assert "| expert | n/a | 4000.0 ± 10.0 | n/a | 1.00 ± 0.00 | n/a | n/a |" in ant
    assert "| airl(s) | 15.0 ± 5.0 | 115.0 ± 5.0 | 0.50 ± 0.00 | 0.60 ± 0.00 | 15 ± 5 | 4096 |" in ant
    assert "random policy -100.0 ± 5.0" in ant and "FAILED" not in ant


def test_progress_line():
    ok = t2.progress_line("ant", "bc", 3, {"normalized_return": 0.12345}, None, 61.6)
    assert ok == "ant bc seed 3: normalized_return=0.123 (62 s)"
    bad = t2.progress_line("ant", "bc", 3, None, {"returncode": 2, "stderr_tail": ["x", "error: y"]}, 5.0)
    assert bad == "ant bc seed 3: FAILED (exit 2) error: y (5 s)"


def test_run_one_records_failure_and_reads_summary(tmp_path):
    import sys
    rdir = tmp_path / "run"
    rdir.mkdir()
    (rdir / "summary.json").write_text("{\"stale\": 1}")
    code = "import sys; print('line1', file=sys.stderr); print('error: bad', file=sys.stderr); sys.exit(2)"
    summary, failure, _ = t2.run_one([sys.executable, "-c", code], rdir)
    assert summary is None and failure["returncode"] == 2 and failure["stderr_tail"] == ["line1", "error: bad"]
    assert not (rdir / "summary.json").exists()  # the stale summary was removed, not read back
    write = f"import json; open({str(rdir / 'summary.json')!r}, 'w').write(json.dumps({{'normalized_return': 0.5}}))"
    summary, failure, _ = t2.run_one([sys.executable, "-c", write], rdir)
    assert failure is None and summary == {"normalized_return": 0.5}
    summary, failure, _ = t2.run_one([sys.executable, "-c", "pass"], rdir)  # exit 0 without a summary
    assert summary is None and failure["returncode"] == 0 and "no readable summary.json" in failure["stderr_tail"][-1]


def test_learning_curves_over_env_steps(tmp_path, monkeypatch):
    drawn = {}
    monkeypatch.setattr("mairl_jax.plots.seed_band", lambda curves, xs, path, ylabel="": drawn.update(
        curves=curves, xs=xs, ylabel=ylabel) or path)
    for algo, ri, steps, seed in (("gail", "s", (100, 200), 0), ("gail", "s", (100, 200), 1), ("bc", "s", (0, 0), 0)):
        rdir = t2.run_dir(tmp_path, "ant", algo, ri, seed)
        rdir.mkdir(parents=True)
        (rdir / "summary.json").write_text(json.dumps({"expert_return": 10.0, "random_return": 0.0,
                                                       "normalized_return": 0.9}))
        rows = [{"iteration": i, "env_steps": st, "return_mean": 2.0 * (i + 1) + seed} for i, st in enumerate(steps)]
        (rdir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    t2.learning_curves("ant", [("gail", "s"), ("bc", "s"), ("mgail", "s")], [0, 1], tmp_path, tmp_path / "c.png", 5)
    assert drawn["xs"].tolist() == [0.0, 50.0, 100.0, 150.0, 200.0] and "env steps" in drawn["ylabel"]
    assert set(drawn["curves"]) == {"gail", "bc (no env steps: final)"}
    gail = drawn["curves"]["gail"]
    assert np.isnan(gail[:, :2]).all()
    np.testing.assert_allclose(gail[:, 2:], [[0.2, 0.3, 0.4], [0.3, 0.4, 0.5]])
    assert drawn["curves"]["bc (no env steps: final)"].tolist() == [[0.9] * 5]  # the final evaluation
