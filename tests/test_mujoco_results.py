"""experiments/mujoco_results.py: time to target from per-seed learning curves, record merging."""
import json

from experiments.mujoco_results import merge, time_to_target


def _rows(norm_returns, expert=100.0, random=0.0):
    return [{"iteration": 10 * (i + 1), "env_steps": 1000 * (i + 1), "wall_s": 30.0 * (i + 1),
             "return_mean": random + n * (expert - random)} for i, n in enumerate(norm_returns)]


def test_time_to_target_uses_the_seed_mean():
    # seed means: 0.45, 0.85, 0.95 -> reached at the third evaluation (90 s, 3000 steps)
    seeds = [_rows([0.5, 1.0, 1.0]), _rows([0.4, 0.7, 0.9])]
    assert time_to_target(seeds, 100.0, 0.0) == (1.5, 3000)


def test_time_to_target_never_reached_and_random_offset():
    assert time_to_target([_rows([0.2, 0.5], 50.0, -10.0)], 50.0, -10.0) == (None, None)
    assert time_to_target([_rows([0.2, 0.91], 50.0, -10.0)], 50.0, -10.0) == (1.0, 2000)


def test_merge_replaces_same_key_only(tmp_path):
    out = tmp_path / "m.json"
    base = {"algo": "mairl", "reward_input": "s,a", "gradient": "model"}
    merge(out, [{**base, "env": "ant", "v": 1}, {**base, "env": "halfcheetah", "v": 1}])
    merge(out, [{**base, "env": "ant", "v": 2}])
    recs = {r["env"]: r["v"] for r in json.loads(out.read_text())["records"]}
    assert recs == {"ant": 2, "halfcheetah": 1}
