"""experiments/ur5_failures.py: distance_stats on a hand-built batch, bad input, and the scripted expert end to end."""
import json

import numpy as np
import pytest

from experiments import ur5_failures as uf

# dist [T = 4, N = 4]: column e is episode e's distance after steps 1..4
DIST = np.array([[0.30, 0.20, 0.10, 0.50],
                 [0.20, 0.04, 0.08, 0.40],
                 [0.10, 0.06, 0.07, 0.30],
                 [0.03, 0.09, 0.06, 0.20]])
# the env's success, deliberately not "final distance < 5 cm": episode 0 ends at 3 cm but failed (as a grasp
# episode can), episode 2 ends at 6 cm and succeeded
SUCCESS = np.array([False, False, True, False])


def test_distance_stats_known_answers():
    s = uf.distance_stats(DIST, SUCCESS)
    assert s["episodes"] == 4 and s["success_rate"] == 0.25
    # final distances sorted: 0.03 0.06 0.09 0.20 (linear interpolation between order statistics)
    np.testing.assert_allclose(list(s["final_pct"].values()), [0.075, 0.1175, 0.167])
    assert list(s["final_pct"]) == ["50", "75", "90"]
    # closest distances 0.03 0.04 0.06 0.20: two of four come within 5 cm
    assert s["ever_within"] == 0.5
    f = s["failures"]
    assert f["n"] == 3
    # the failed episodes (0, 1, 3): closest 0.03 0.04 0.20
    np.testing.assert_allclose(list(f["closest_pct"].values()), [0.032, 0.04, 0.168])
    # T = 4: 25 / 50 / 75 / 99 % of the episode are rows 0 / 1 / 2 / 3; medians over episodes 0, 1, 3
    assert list(f["median_at"]) == ["25", "50", "75", "99"]
    np.testing.assert_allclose(list(f["median_at"].values()), [0.30, 0.20, 0.10, 0.09])


def test_distance_stats_without_failures_and_bad_shapes():
    s = uf.distance_stats(DIST, np.ones(4, bool))
    assert s["success_rate"] == 1.0 and s["failures"]["n"] == 0
    assert set(s["failures"]["closest_pct"].values()) == {None} and set(s["failures"]["median_at"].values()) == {None}
    with pytest.raises(ValueError, match="dist must be"):
        uf.distance_stats(DIST, SUCCESS[:3])


def test_suction_stats_known_answers():
    from envs import ur5_grasp

    assert (uf.OBS_SUCTION, uf.OBS_ATTACHED, uf.TOUCH) == (ur5_grasp.OBS_SUCTION, ur5_grasp.OBS_ATTACHED,
                                                            ur5_grasp.TOUCH)
    # DIST's closest steps per episode: 3, 1, 3, 3 (0-based rows); episode 2 attached (and succeeded)
    suction = np.array([[0, 0, 0, 0], [0, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 0]], float)
    attached = np.zeros((4, 4))
    attached[2:, 2] = 1
    s = uf.suction_stats(DIST, suction, attached, SUCCESS, touch=0.035)
    assert s["attached"] == 0.25
    assert s["touched_never_attached"] == 0.25  # episode 0 came within 3.5 cm (3 cm) and never attached
    # the failed episodes 0, 1, 3: suction at their closest step on, on, off
    assert s["failed_suction_on_at_closest"] == pytest.approx(2 / 3)
    assert uf.suction_stats(DIST, suction, attached, np.ones(4, bool))["failed_suction_on_at_closest"] is None


def test_step_index_of_a_100_step_episode():
    assert [uf.step_index(p, 100) for p in uf.AT_PERCENT] == [24, 49, 74, 98]
    assert uf.step_index(100, 100) == 99 and uf.step_index(0, 100) == 0


def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    from mairl_jax.config import preset_config, to_dict

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(to_dict(preset_config("ur5_reach", "tiny", run_dir=str(run)))))
    cases = [([str(tmp_path / "missing")], "no such run directory"),
             ([str(run)], "no checkpoints/"),  # a config, never a saved state
             ([str(run), "--env", "ur5_grasp"], "trained on ur5_reach, not ur5_grasp")]
    for argv, message in cases:
        assert uf.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, err


def test_scripted_expert_end_to_end(tmp_path, capsys):
    """The CLI path (env from --env, rollout, the env's success, table, JSON) on 4 episodes of the reach expert,
    whose success the env reports as 1 (mairl_jax/data/experts/ur5_reach_meta.json: 500 / 500)."""
    out = tmp_path / "expert.json"
    assert uf.main(["expert", "--env", "ur5_reach", "--episodes", "4", "--seed", "0", "--out", str(out)]) == 0
    assert "mode" in capsys.readouterr().out
    rec = json.loads(out.read_text())
    assert {k: rec[k] for k in ("env", "episodes", "seed", "episode_length")} == \
        {"env": "ur5_reach", "episodes": 4, "seed": 0, "episode_length": 100}
    assert rec["commit"] and rec["device"] and list(rec["results"]) == ["mode"]
    s = rec["results"]["mode"]
    # reach's env success is "final distance < 5 cm": success 1 means every final distance is under 5 cm
    assert s["success_rate"] == 1.0 and s["ever_within"] == 1.0 and s["final_pct"]["90"] < uf.RADIUS
    assert s["failures"]["n"] == 0
