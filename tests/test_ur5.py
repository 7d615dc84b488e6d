"""UR5 reach / grasp (envs/ur5.py, ur5_reach.py, ur5_grasp.py): kinematics vs DH, action clipping and bounds,
success, suction attach and release, the scripted experts, the shipped demos, tiny MAIRL runs through the CLI."""
import json
import os
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import ROOT
from envs import registry, ur5
from envs import ur5_kinematics as kin
from mairl_jax import data
from mairl_jax.run.inputs import EXPERTS_DIR

if str(ROOT) not in sys.path:  # experiments/ is not an installed package
    sys.path.insert(0, str(ROOT))
EXPERTS = EXPERTS_DIR
DIMS = {"ur5_reach": (15, 6), "ur5_grasp": (21, 7)}
SLOW = pytest.mark.skipif(not os.environ.get("MAIRL_SLOW_TESTS"), reason="slow (set MAIRL_SLOW_TESTS=1)")


def test_model_fingertip_matches_dh_forward_kinematics():
    model = mujoco.MjModel.from_xml_path(str(ur5.ASSET))
    d = mujoco.MjData(model)
    configs = [np.zeros(6), ur5.Q_START, np.array([np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.3]),
               *np.random.default_rng(0).uniform(-np.pi, np.pi, (4, 6))]
    for q in configs:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        site = d.site("fingertip").xpos
        dh = np.asarray(kin.fingertip_pos(jnp.asarray(q, jnp.float32)))
        assert np.linalg.norm(site - dh) < 1e-3, (q, site, dh)
    # the DH zero pose: arm stretched along -x, a2 + a3 = 0.81725 m out, d4 to the side, d1 - d5 - d6 - cup height
    np.testing.assert_allclose(np.asarray(kin.fingertip_pos(jnp.zeros(6))),
                               [-0.81725, -0.10915 - 0.0823 - kin.TOOL_LENGTH, 0.089159 - 0.09465], atol=1e-5)
    assert [round(float(m), 3) for m in model.body_mass[1:7]] == [3.7, 8.393, 2.275, 1.219, 1.219, 0.238]


def test_start_pose_is_the_middle_of_the_right_face():
    tip = np.asarray(kin.fingertip_pos(jnp.asarray(ur5.Q_START)))
    assert np.linalg.norm(tip - ur5.START) < 1e-3
    assert ur5.START[1] == ur5.BOX_LO[1] and np.isclose(ur5.START[0], (ur5.BOX_LO[0] + ur5.BOX_HI[0]) / 2)
    np.testing.assert_allclose(ur5.BOX_HI - ur5.BOX_LO, [0.5, 0.7, 0.4], atol=1e-6)


def test_command_clips_the_step_and_respects_bounds():
    q = jnp.asarray(ur5.Q_START)
    small = jnp.array([0.1, -0.1, 0.1, 0.0, 0.1, -0.1])
    np.testing.assert_allclose(ur5.command(q, small) - q, 0.3 * small, atol=1e-6)
    # beyond [-1, 1] the action is clipped: the step is at most 0.3 rad per joint
    big = jnp.array([5.0, 0.0, 0.0, 0.0, 0.0, -7.0])
    np.testing.assert_allclose(ur5.command(q, big) - q, [0.3, 0, 0, 0, 0, -0.3], atol=1e-6)
    # the joint bounds: shoulder_lift at its upper bound 0 stays there
    q_top = q.at[1].set(0.0)
    assert float(ur5.command(q_top, jnp.array([0, 1.0, 0, 0, 0, 0]))[1]) <= 0.0
    # a command that would take the fingertip out of the box (the start is ON the right face) is refused
    outward = jnp.array(np.asarray(kin.ik_step(q, jnp.asarray(ur5.START) + jnp.array([0, -0.1, 0]), q)) / 0.3)
    outward = outward / jnp.max(jnp.abs(outward))
    np.testing.assert_array_equal(ur5.command(q, outward), q)
    inward = -outward
    assert not np.allclose(ur5.command(q, inward), q)


def test_suction_attaches_carries_and_releases():
    from envs import ur5_grasp as g

    obj, shape = jnp.array([0.4, 0.0, 0.0]), 2  # a cylinder: top at 7 cm
    top = obj + jnp.array([0, 0, g.HEIGHTS[shape]])
    far = top + jnp.array([0, 0, 0.05])
    o, att, off = g.object_update(far, True, obj, jnp.zeros(()), jnp.zeros(3), shape)
    assert float(att) == 0 and np.allclose(o, obj)  # suction on but 5 cm away: nothing
    o, att, off = g.object_update(top + 0.01, False, obj, jnp.zeros(()), jnp.zeros(3), shape)
    assert float(att) == 0  # touching but suction off: nothing
    o, att, off = g.object_update(top + 0.005, True, obj, jnp.zeros(()), jnp.zeros(3), shape)
    assert float(att) == 1 and np.allclose(o, obj)  # attaches where it stands
    lifted = top + 0.005 + jnp.array([0.1, 0, 0.2])
    o, att, off = g.object_update(lifted, True, o, att, off, shape)
    np.testing.assert_allclose(o, obj + jnp.array([0.1, 0, 0.2]), atol=1e-6)  # carried rigidly
    o, att, off = g.object_update(lifted, False, o, att, off, shape)
    assert float(att) == 0 and np.allclose(o, [0.5, 0.0, 0.0], atol=1e-6)  # released: back on the table
    # gradients of the carried object's height through the fingertip are finite and nonzero
    def height(q):
        tip = kin.fingertip_pos(q)
        return g.object_update(tip, True, obj, jnp.ones(()), obj - top, shape)[0][2]
    grad = jax.grad(height)(jnp.asarray(ur5.Q_START))
    assert np.all(np.isfinite(grad)) and np.linalg.norm(grad) > 0.1


@pytest.mark.parametrize("name", sorted(DIMS))
def test_scripted_expert_succeeds_and_reward_is_success(name):
    from experiments import ur5_expert
    from mairl_jax.run import evaluate

    env = registry.make(name, backend="native")
    assert (env.spec.obs_dim, env.spec.act_dim, env.spec.episode_length) == (*DIMS[name], 100)
    obs, act, rew = ur5_expert.record(env, jax.random.PRNGKey(7), 16)
    assert obs.shape == (16, 101, DIMS[name][0]) and act.shape == (16, 100, DIMS[name][1])
    assert np.all(rew[:, :-1] == 0)  # reward only on the last step ...
    assert rew[:, -1].mean() >= 15 / 16  # ... and it is 1 for (nearly) every expert episode
    if name == "ur5_reach":
        final = np.linalg.norm(obs[:, -1, 12:15], axis=-1)
        np.testing.assert_array_equal(rew[:, -1], (final < ur5.SUCCESS_RADIUS).astype(np.float32))
    else:
        np.testing.assert_array_equal(rew[:, -1], (obs[:, -1, 15] >= 0.05).astype(np.float32))
        assert set(np.argmax(obs[:, 0, 18:21], axis=1)) == {0, 1, 2}  # all three shapes drawn
    rand = evaluate.episode_returns(env, evaluate.random_act_fn(env.spec), jax.random.PRNGKey(3), 16)
    assert float(jnp.mean(rand)) <= 2 / 16


@pytest.mark.parametrize("name", sorted(DIMS))
def test_shipped_demos_are_valid(name):
    obs_dim, act_dim = DIMS[name]
    demos = data.load(EXPERTS / f"{name}.npz", obs_dim=obs_dim, act_dim=act_dim, env=name)
    meta = json.loads((EXPERTS / f"{name}_meta.json").read_text())
    assert demos.num_episodes == meta["episodes"] == 50
    assert np.isclose(np.mean(demos.returns()), meta["demo_success"]) and meta["demo_success"] >= 0.98
    assert meta["expert_return"]["mean"] >= 0.98 and meta["random_return"]["mean"] <= 0.05
    assert np.all(np.abs(demos.act) <= 1.0)
    # the shipped demos are what the shipped expert does: its action on every demo observation (an expert change
    # without regenerating the demos fails here)
    from experiments import ur5_expert

    rows = data.to_transitions(demos)
    np.testing.assert_allclose(np.asarray(ur5_expert.act_fn(name)(rows.obs, None)), demos.act, atol=1e-4)


def test_normaliser_floor_puts_exploring_transitions_at_unit_scale():
    """The slow expert's stds (joint actions 0.01-0.04) are floored at a quarter of uniform-random-action
    transitions' (normalizer.FLOOR_FRACTION): the centre stays the expert's, no std shrinks, the action std
    becomes a quarter of the box's 1/sqrt(3), and exploring transitions sit a few stds out instead of tens; a
    floor below the expert's stds changes nothing."""
    from mairl_jax.nets import normalizer

    env = registry.make("ur5_reach", backend="native")
    expert = data.to_transitions(data.load(EXPERTS / "ur5_reach.npz", obs_dim=15, act_dim=6, env="ur5_reach"))
    plain = normalizer.fit(expert.obs, expert.act, expert.next_obs)
    norm = normalizer.fit_with_exploration(env, jax.random.PRNGKey(0), expert, 4, 25)
    assert float(plain.act_std.max()) < 0.05 and float(norm.act_std.min()) > 0.1
    for name in ("obs_mean", "act_mean", "delta_mean"):
        np.testing.assert_array_equal(getattr(norm, name), getattr(plain, name))
    for name in ("obs_std", "act_std", "delta_std"):
        assert np.all(np.asarray(getattr(norm, name)) >= np.asarray(getattr(plain, name)))
    ref = normalizer.exploration(env, jax.random.PRNGKey(1), 4, 25)
    rms = lambda x: float(jnp.sqrt(jnp.mean(x ** 2)))
    assert rms(norm.act(ref.act)) < 5 and rms(norm.delta(ref.next_obs - ref.obs)) < 5
    assert rms(plain.act(ref.act)) > 10 and rms(plain.delta(ref.next_obs - ref.obs)) > 10
    tiny = plain.replace(obs_std=plain.obs_std * 0.5, act_std=plain.act_std * 0.5, delta_std=plain.delta_std * 0.5)
    same = normalizer.fit(expert.obs, expert.act, expert.next_obs, floor=tiny)
    for name in ("obs_std", "act_std", "delta_std"):
        np.testing.assert_array_equal(getattr(same, name), getattr(plain, name))


# reach always; grasp (the same harness path, another ~60 s of compile) with MAIRL_SLOW_TESTS=1
@pytest.mark.parametrize("name", ["ur5_reach", pytest.param("ur5_grasp", marks=SLOW)])
def test_tiny_mairl_run_through_the_cli(name, run_cli, tmp_path):
    res = run_cli("--env", name, "--preset", "tiny", "--reward-input", "s,a", "--seed", "0", "--backend", "native",
                  "--run-dir", str(tmp_path))
    assert res.returncode == 0, res.stderr[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    meta = json.loads((EXPERTS / f"{name}_meta.json").read_text())
    # the reference returns are the meta's success rates; the tiny policy's return is a success rate in [0, 1]
    assert s["expert_return"] == meta["expert_return"]["mean"] and s["random_return"] == meta["random_return"]["mean"]
    assert s["env_steps"] == 4 * 4 * 8 and s["nonfinite_updates"] == 0
    assert s["demos_digest"] == data.digest(data.load(EXPERTS / f"{name}.npz"))
    assert 0.0 <= s["return_mean"] <= 1.0 and 0.0 <= s["return_mean_action"] <= 1.0
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    # normalised inputs keep D and F sane (a constant demo dimension once gave disc_loss 5e4, model_err 3e5)
    assert rows and all(r["disc_loss"] < 20 and r["model_err_1"] < 100 for r in rows)
    assert s["rollout_html"] and "<html" in (tmp_path / "rollout.html").read_text()[:2000].lower()


def test_table3_plan_and_table(tmp_path):
    from experiments import table3_ur5 as t3

    args = t3.parse_args(["--seeds", "2", "--budget", "5", "--runs-dir", str(tmp_path), "--",
                          "--policy.action-bound", "tanh"])
    jobs = t3.plan(args)
    assert len(jobs) == 2 * 8 * 2 and {j[1] for j in jobs} == {"mairl", "mairl_et", "mairl_et3", "mairl_bc", "bc",
                                                                 "mgail", "gail", "airl"}
    hybrid = [j[-1] for j in jobs if j[1] == "mairl_bc"][0]  # MAIRL with the BC term: --algo mairl plus its flag
    assert hybrid[hybrid.index("--algo") + 1] == "mairl" and float(hybrid[hybrid.index("--policy.bc-weight") + 1]) > 0
    game = [j[-1] for j in jobs if j[1] == "mairl_et"][0]  # the expert term at the game's weight, no BC term
    assert float(game[game.index("--policy.expert-term-weight") + 1]) == 1 and "--policy.bc-weight" not in game
    assert game[game.index("--train.iterations") + 1] == "2400" and "--train.iterations" not in hybrid
    et3 = [j[-1] for j in jobs if j[1] == "mairl_et3"][0]
    weight = et3.index("--policy.expert-term-weight") + 1
    assert et3.count("--policy.expert-term-weight") == 1 and float(et3[weight]) == 3
    assert et3[et3.index("--train.iterations") + 1] == "1200" and t3.label("mairl_et3", "s,a") == "MAIRL(s,a)+ET3"
    pure = [j[-1] for j in jobs if j[1] == "mairl"][0]  # the paper's generator: the preset's expert term off
    assert all(float(c[c.index("--policy.expert-term-weight") + 1]) == 0 for c in (pure, hybrid))
    given = [j[-1] for j in t3.plan(t3.parse_args(["--iterations", "7", "--only", "mairl_et"]))]
    assert all(c.count("--train.iterations") == 1 and c[c.index("--train.iterations") + 1] == "7" for c in given)
    assert t3.label("mairl_bc", "s,a") == "MAIRL(s,a)+BC" and "mairl_bc-sa-s0" in str(jobs[[j[1] for j in jobs].index(
        "mairl_bc")][-2])
    cmd = jobs[0][-1]
    assert cmd[cmd.index("--train.max-minutes") + 1] == "5.0" and cmd[-2:] == ["--policy.action-bound", "tanh"]
    assert cmd[cmd.index("--train.eval-episodes") + 1] == "100"
    summaries = [{"return_mean": 0.5, "return_mean_action": 0.75, "wall_s": 10.0, "env_steps": 800}]
    rec = t3.aggregate("ur5_reach", "mairl", "s,a", summaries, [0], "cmd", [])
    meta = {"eval_episodes": 100, "seeds": [0], "commit": "abc", "device": "cpu"}
    table = t3.env_table("ur5_reach", t3.reference_records("ur5_reach") + [rec], meta)
    assert "| MAIRL(s,a) | 50 ± 0 | 75 ± 0 | 52 | 800 | 10 |" in table and "| expert | 100 ± 0 |" in table
    fewer = t3.env_table("ur5_reach", [rec], {**meta, "seeds": [0, 1]})  # a row with fewer seeds than the table's
    assert "| MAIRL(s,a) (1 of 2 seeds) | 50 ± 0 |" in fewer


def test_table3_plot_only_keeps_earlier_rows_only_where_nothing_was_rerun(tmp_path):
    from experiments import table2_mujoco as t2
    from experiments import table3_ur5 as t3

    old = {"commit": "0123456789abc", "records": [
        t3.aggregate("ur5_reach", a, "s,a", [{"return_mean": v, "return_mean_action": v, "wall_s": 1.0,
                                               "env_steps": 8}], [0], "old cmd", [])
        for a, v in (("mairl", 0.1), ("gail", 0.2), ("mgail", 0.3))]}
    old["records"][-1]["kept_from"] = "first.json (commit fedcba9876)"  # kept once already: its origin stays
    (tmp_path / "old.json").write_text(json.dumps(old))
    fresh = t2.run_dir(tmp_path / "runs", "ur5_reach", "mairl", "s,a", 0)
    fresh.mkdir(parents=True)
    (fresh / "summary.json").write_text(json.dumps({"return_mean": 0.9, "return_mean_action": 0.95, "wall_s": 2.0,
                                                    "env_steps": 16}))
    from mairl_jax import cli
    from mairl_jax.config import to_dict

    made = cli.parse(["--env", "ur5_reach", "--algo", "mairl", "--reward-input", "s,a", "--preset", "cpu", "--seed",
                      "0", "--train.iterations", "7", "--policy.lr-decay", "linear"])
    saved = to_dict(made)
    del saved["policy"]["binary_actions"]  # a run older than the field: it loads (and ran) as `none`
    (fresh / "config.json").write_text(json.dumps(saved))
    args = t3.parse_args(["--envs", "ur5_reach", "--seeds", "1", "--only", "mairl,gail,airl,mgail", "--plot-only",
                          "--runs-dir", str(tmp_path / "runs"), "--keep", str(tmp_path / "old.json"),
                          "--budget", "5"])
    rows = {r["method"]: r for r in t3.records_from_runs(args) if "algo" in r}
    assert rows["MAIRL(s,a)"]["return_mean"]["mean"] == 0.9 and "kept_from" not in rows["MAIRL(s,a)"]
    # the record names the flags its run was made with (read back from config.json), not --plot-only's own
    cmd = rows["MAIRL(s,a)"]["command"]
    assert "--train.iterations 7" in cmd and "--policy.lr-decay linear" in cmd and "max-minutes" not in cmd, cmd
    assert "--seed '{seed}'" in cmd and "--preset cpu" in cmd and "--policy.binary-actions none" in cmd, cmd
    assert rows["GAIL(s,a)"]["return_mean"]["mean"] == 0.2 and "0123456789" in rows["GAIL(s,a)"]["kept_from"]
    assert rows["AIRL(s,a)"]["return_mean"] is None and "kept_from" not in rows["AIRL(s,a)"]
    assert rows["MGAIL(s,a)"]["kept_from"] == "first.json (commit fedcba9876)"


def test_table3_plot_only_adds_the_kept_seeds_of_the_same_command(tmp_path):
    from experiments import table2_mujoco as t2
    from experiments import table3_ur5 as t3
    from mairl_jax import cli
    from mairl_jax.config import to_dict

    run = t2.run_dir(tmp_path / "runs", "ur5_reach", "gail", "s,a", 1)
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({"return_mean": 0.6, "return_mean_action": 0.7, "wall_s": 2.0,
                                                  "env_steps": 16}))
    made = cli.parse(["--env", "ur5_reach", "--algo", "gail", "--reward-input", "s,a", "--preset", "cpu", "--seed", "1",
                      "--train.max-minutes", "9"])
    (run / "config.json").write_text(json.dumps(to_dict(made)))
    args = ["--envs", "ur5_reach", "--seeds", "3", "--only", "gail", "--plot-only", "--runs-dir", str(tmp_path / "runs")]
    fresh_cmd = [r for r in t3.records_from_runs(t3.parse_args(args)) if "algo" in r][0]["command"]
    same = fresh_cmd.replace(str(t2._rel(run.parent)), "elsewhere/ur5_reach")  # another runs dir, same flags
    for cmd, merged in ((same, True), (fresh_cmd.replace("max-minutes 9.0", "max-minutes 5.0"), False)):
        old = {"commit": "0123456789abc", "records": [t3.aggregate(
            "ur5_reach", "gail", "s,a", [{"return_mean": v, "return_mean_action": v, "wall_s": 1.0, "env_steps": 8}
                                        for v in (0.2, 0.4)], [0, 1], cmd, [])]}
        (tmp_path / "old.json").write_text(json.dumps(old))
        row = [r for r in t3.records_from_runs(t3.parse_args([*args, "--keep", str(tmp_path / "old.json")]))
               if "algo" in r][0]
        if merged:  # seed 0 from the kept row; seed 1 from the run (the kept seed 1 is not used)
            assert row["seeds"] == [0, 1] and row["per_seed"]["return_mean"] == [0.2, 0.6], row
            assert row["kept_seeds"]["seeds"] == [0] and "0123456789" in row["kept_seeds"]["from"]
            meta = {"eval_episodes": 100, "seeds": [0, 1, 2], "commit": "abc", "device": "cpu"}
            assert "GAIL: seeds 0 of the same command kept from" in t3.env_table("ur5_reach", [row], meta)
        else:
            assert row["seeds"] == [1] and "kept_seeds" not in row, row
    out = tmp_path / "out" / "table3.json"
    plot_args = t3.parse_args([*args, "--out", str(out), "--keep-figures"])
    t3.write_outputs(t3.records_from_runs(plot_args), plot_args)
    assert sorted(p.name for p in out.parent.iterdir()) == ["table3.json", "table3.md"]  # no figure redrawn


def test_table3_reuse_reads_finished_runs_back_instead_of_rerunning(tmp_path, monkeypatch):
    from experiments import table2_mujoco as t2
    from experiments import table3_ur5 as t3

    finished = {"return_mean": 0.9, "return_mean_action": 0.95, "wall_s": 2.0, "env_steps": 16,
                "demos_digest": t3.shipped_demos_digest("ur5_reach")}
    for seed, summary in ((0, finished), (1, {**finished, "demos_digest": "other"}), (2, {**finished, "demos_digest": None})):
        done = t2.run_dir(tmp_path, "ur5_reach", "mairl", "s,a", seed)
        done.mkdir(parents=True)
        (done / "summary.json").write_text(json.dumps(summary))
    ran = []
    monkeypatch.setattr(t2, "run_one", lambda cmd, rdir: ran.append(rdir) or (None, {"returncode": 1,
                                                                                     "stderr_tail": []}, 0.0))
    args = t3.parse_args(["--envs", "ur5_reach", "--seeds", "4", "--only", "mairl", "--reuse", "--runs-dir",
                          str(tmp_path)])
    rec = [r for r in t3.run_all(args) if r.get("algo") == "mairl"][0]
    # seed 0 is read back; 1 (other demos), 2 (demos not named) and 3 (missing) are rerun
    assert ran == [t2.run_dir(tmp_path, "ur5_reach", "mairl", "s,a", s) for s in (1, 2, 3)]
    assert rec["seeds"] == [0] and rec["return_mean"]["mean"] == 0.9 and [f["seed"] for f in rec["failed"]] == [1, 2, 3]


def test_table3_notes_rows_not_trained_on_the_shipped_demos():
    from experiments import table3_ur5 as t3

    base = {"return_mean": 0.5, "return_mean_action": 0.5, "wall_s": 1.0, "env_steps": 8}
    shipped = t3.shipped_demos_digest("ur5_grasp")
    rec = t3.aggregate("ur5_grasp", "bc", "s", [{**base, "demos_digest": d} for d in (shipped, "0" * 16, None)],
                       [0, 1, 2], "cmd", [])
    assert t3.demos_provenance("ur5_grasp", rec) == (1, 1)
    table = t3.env_table("ur5_grasp", [rec], {"eval_episodes": 100, "seeds": [0, 1, 2], "commit": "abc",
                                               "device": "cpu"})
    assert "- BC: 1 of its runs trained on other demonstrations" in table and "- BC: 1 of its runs predate" in table
    clean = t3.aggregate("ur5_grasp", "bc", "s", [{**base, "demos_digest": shipped}], [0], "cmd", [])
    assert t3.demos_provenance("ur5_grasp", clean) == (0, 0) and "demonstrations" not in t3.env_table(
        "ur5_grasp", [clean], {"eval_episodes": 100, "seeds": [0], "commit": "abc", "device": "cpu"})
