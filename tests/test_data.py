"""Tests of mairl_jax.data: the demo file format, its validation, transitions, sampling and the inspect CLI."""
from __future__ import annotations

import dataclasses

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from mairl_jax import data
from mairl_jax.data import cli as data_cli

REPO = pathlib.Path(__file__).resolve().parents[1]
OBS_DIM, ACT_DIM = 3, 2


def _episode(rng, steps: int, terminated: bool, offset: float = 0.0):
    """(obs [L+1, 3], act [L, 2], rew [L], terminated) with distinctive obs values."""
    obs = offset + np.arange((steps + 1) * OBS_DIM, dtype=np.float32).reshape(steps + 1, OBS_DIM)
    act = rng.normal(size=(steps, ACT_DIM)).astype(np.float32)
    rew = rng.normal(size=(steps,)).astype(np.float32)
    return obs, act, rew, terminated


@pytest.fixture
def demos() -> data.Demonstrations:
    rng = np.random.default_rng(0)
    episodes = [_episode(rng, 2, True, 0.0), _episode(rng, 1, False, 100.0), _episode(rng, 3, True, 200.0)]
    return data.from_episodes("toy", episodes)


def _raw(demos: data.Demonstrations) -> dict:
    """The file's arrays, to be corrupted one at a time."""
    return {
        "format_version": np.array(1),
        "env": np.array(demos.env),
        "ep_len": demos.ep_len.copy(),
        "obs": demos.obs.copy(),
        "act": demos.act.copy(),
        "rew": demos.rew.copy(),
        "terminated": demos.terminated.copy(),
    }


# --- round trip and accessors ------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path, demos):
    path = tmp_path / "demos.bin"  # a non-.npz name: save must not append a suffix
    data.save(path, demos)
    assert sorted(os.listdir(tmp_path)) == ["demos.bin"]  # no temporary file left behind
    loaded = data.load(path, obs_dim=OBS_DIM, act_dim=ACT_DIM, env="toy")
    assert loaded.env == "toy"
    for field in ("obs", "act", "rew", "ep_len", "terminated"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(demos, field))
    assert (loaded.obs.dtype, loaded.act.dtype, loaded.rew.dtype) == (np.float32,) * 3
    assert loaded.ep_len.dtype == np.int64 and loaded.terminated.dtype == bool


def test_digest_names_the_episodes_not_the_file(tmp_path, demos):
    data.save(tmp_path / "a.npz", demos)
    assert data.digest(data.load(tmp_path / "a.npz")) == data.digest(demos)
    changed = dataclasses.replace(demos, act=demos.act.copy())
    changed.act[-1, 0] += 1e-3
    assert data.digest(changed) != data.digest(demos) and len(data.digest(demos)) == 16


def test_save_casts_float64_to_float32(tmp_path, demos):
    wide = data.Demonstrations("toy", demos.obs.astype(np.float64), demos.act, demos.rew, demos.ep_len,
                               demos.terminated)
    data.save(tmp_path / "d.npz", wide)
    with np.load(tmp_path / "d.npz") as npz:
        assert npz["obs"].dtype == np.float32


def test_save_refuses_invalid_and_keeps_existing_file(tmp_path, demos):
    path = tmp_path / "d.npz"
    data.save(path, demos)
    bad = data.Demonstrations("toy", demos.obs[:-1], demos.act, demos.rew, demos.ep_len, demos.terminated)
    with pytest.raises(data.DemoError, match="field 'obs'"):
        data.save(path, bad)
    assert sorted(os.listdir(tmp_path)) == ["d.npz"]
    np.testing.assert_array_equal(data.load(path).obs, demos.obs)


def test_properties_episode_returns_summary(demos):
    assert (demos.num_episodes, demos.num_steps, demos.obs_dim, demos.act_dim) == (3, 6, OBS_DIM, ACT_DIM)
    obs, act, rew = demos.episode(1)
    assert obs.shape == (2, OBS_DIM) and act.shape == (1, ACT_DIM) and rew.shape == (1,)
    assert obs[0, 0] == 100.0  # episode 1's own s_0, not a neighbour's row
    np.testing.assert_array_equal(demos.episode(-1)[0], demos.episode(2)[0])
    with pytest.raises(IndexError):
        demos.episode(3)
    expected = np.array([demos.episode(i)[2].astype(np.float64).sum() for i in range(3)])
    np.testing.assert_allclose(demos.returns(), expected)
    s = data.summary(demos)
    assert s == {"env": "toy", "episodes": 3, "steps": 6, "obs_dim": OBS_DIM, "act_dim": ACT_DIM,
                 "return_mean": pytest.approx(expected.mean()), "return_std": pytest.approx(expected.std())}


# --- transitions and sampling ------------------------------------------------------------------------------------


def test_to_transitions_boundaries_and_term(demos):
    tr = data.to_transitions(demos)
    assert tr.obs.shape == (6, OBS_DIM) and tr.next_obs.shape == (6, OBS_DIM) and tr.act.shape == (6, ACT_DIM)
    # First column of obs is offset + 3 * t, so s_t -> s_{t+1} is +3 inside an episode.
    first = np.asarray(tr.obs[:, 0])
    np.testing.assert_array_equal(first, [0, 3, 100, 200, 203, 206])
    np.testing.assert_array_equal(np.asarray(tr.next_obs[:, 0]), first + 3)  # never crosses into next episode
    np.testing.assert_array_equal(np.asarray(tr.act), demos.act)
    # Episodes: (2 steps, terminated), (1, truncated), (3, terminated).
    np.testing.assert_array_equal(np.asarray(tr.term), [0, 1, 0, 0, 0, 1])
    assert tr.term.dtype == np.float32


def test_sample_deterministic_shapes_and_rows_consistent(demos):
    tr = data.to_transitions(demos)
    sample = jax.jit(data.sample, static_argnums=2)
    a = sample(jax.random.PRNGKey(0), tr, 64)
    b = sample(jax.random.PRNGKey(0), tr, 64)
    c = sample(jax.random.PRNGKey(1), tr, 64)
    assert a.obs.shape == (64, OBS_DIM) and a.next_obs.shape == (64, OBS_DIM)
    assert a.act.shape == (64, ACT_DIM) and a.term.shape == (64,)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.obs), np.asarray(c.obs))
    # Every sampled row must be one whole transition: the same index was used for all fields.
    def flat(t):  # [n, 2 * obs_dim + act_dim + 1]: one whole transition per row
        return np.concatenate([np.asarray(t.obs), np.asarray(t.act), np.asarray(t.next_obs),
                               np.asarray(t.term)[:, None]], axis=1)
    rows = {tuple(r) for r in flat(tr).tolist()}
    assert all(tuple(r) in rows for r in flat(a).tolist())


# --- from_episodes validation --------------------------------------------------------------------------------------


def test_from_episodes_rejects_obs_without_final_state():
    rng = np.random.default_rng(0)
    good = _episode(rng, 2, True)
    obs, act, rew, term = _episode(rng, 2, False)
    with pytest.raises(data.DemoError, match=r"episode 1, field 'obs'"):
        data.from_episodes("toy", [good, (obs[:-1], act, rew, term)])


def test_from_episodes_rejects_inconsistent_dims():
    rng = np.random.default_rng(0)
    obs, act, rew, term = _episode(rng, 2, True)
    with pytest.raises(data.DemoError, match=r"episode 1, field 'act'"):
        data.from_episodes("toy", [(obs, act, rew, term), (obs, act[:, :1], rew, term)])


# --- load validation -----------------------------------------------------------------------------------------------


def _set(field, value_fn):
    """A corruption replacing raw[field] by value_fn(raw[field])."""
    def corrupt(raw, path):
        raw[field] = value_fn(raw[field])
        np.savez_compressed(path, **raw)
    return corrupt


def _poke(field, row, value):
    """A corruption writing `value` into row `row` of raw[field]."""
    def fn(arr):
        arr[row] = value
        return arr
    return _set(field, fn)


def _write_empty_episode(raw, path):
    # A self-consistent file whose episode 1 has zero steps (1 obs row, no act/rew rows).
    raw["ep_len"] = np.array([2, 0, 3])
    raw["obs"] = np.concatenate([raw["obs"][:3], raw["obs"][3:4], raw["obs"][5:]])
    raw["act"] = np.concatenate([raw["act"][:2], raw["act"][3:]])
    raw["rew"] = np.concatenate([raw["rew"][:2], raw["rew"][3:]])
    np.savez_compressed(path, **raw)


def _write_missing_key(raw, path):
    del raw["terminated"]
    np.savez_compressed(path, **raw)


def _write_truncated(raw, path):
    np.savez_compressed(path, **raw)
    blob = path.read_bytes()
    path.write_bytes(blob[: len(blob) // 2])


def _write_pickled(raw, path):
    raw["obs"] = np.array([np.zeros(3), np.zeros(2)], dtype=object)
    np.savez(path, **raw)  # np.savez pickles object arrays by default


def _write_text(raw, path):
    path.write_text("obs,act\n1,2\n")


def _write_nothing(raw, path):
    pass


def _write_plain(raw, path):
    np.savez_compressed(path, **raw)


# (id, corruption, load kwargs, substrings the message must contain). Rows of obs: ep0 0-2, ep1 3-4, ep2 5-8;
# rows of act/rew: ep0 0-1, ep1 2, ep2 3-5.
MALFORMED = [
    ("obs_length", _set("obs", lambda a: a[:-1]), {}, ["field 'obs'", "length mismatch"]),
    ("act_length", _set("act", lambda a: a[:-1]), {}, ["field 'act'", "length mismatch"]),
    ("rew_length", _set("rew", lambda a: np.concatenate([a, a[:1]])), {}, ["field 'rew'", "length mismatch"]),
    ("terminated_length", _set("terminated", lambda a: a[:2]), {}, ["field 'terminated'", "length mismatch"]),
    ("empty_episode", _write_empty_episode, {}, ["episode 1", "field 'ep_len'", "empty episode"]),
    ("no_episodes", _set("ep_len", lambda a: a[:0]), {}, ["field 'ep_len'", "at least one episode"]),
    ("wrong_obs_dim", _write_plain, {"obs_dim": 4}, ["field 'obs'", "obs_dim 4", "obs_dim 3"]),
    ("wrong_act_dim", _write_plain, {"act_dim": 5}, ["field 'act'", "act_dim 5", "act_dim 2"]),
    ("wrong_env", _write_plain, {"env": "halfcheetah"}, ["field 'env'", "'halfcheetah'", "'toy'"]),
    ("obs_ndim", _set("obs", lambda a: a.ravel()), {}, ["field 'obs'", "2-d"]),
    ("obs_strings", _set("obs", lambda a: a.astype(str)), {}, ["field 'obs'", "numeric"]),
    ("format_version", _set("format_version", lambda a: np.array(2)), {}, ["field 'format_version'"]),
    ("nan_obs", _poke("obs", 4, np.nan), {}, ["episode 1", "field 'obs'", "nan"]),
    ("inf_act", _poke("act", 3, np.inf), {}, ["episode 2", "field 'act'", "inf"]),
    ("inf_rew", _poke("rew", 1, -np.inf), {}, ["episode 0", "field 'rew'", "-inf"]),
    ("missing_key", _write_missing_key, {}, ["field 'terminated'", "present"]),
    ("pickled_payload", _write_pickled, {}, ["field 'obs'", "pickled payload refused"]),
    ("truncated_file", _write_truncated, {}, ["truncated"]),
    ("not_a_zip", _write_text, {}, ["not a zip"]),
    ("missing_file", _write_nothing, {}, ["no such file"]),
]


@pytest.mark.parametrize("corrupt,kwargs,expected", [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED])
def test_load_rejects_malformed(tmp_path, demos, corrupt, kwargs, expected):
    path = tmp_path / "bad.npz"
    corrupt(_raw(demos), path)
    with pytest.raises(data.DemoError) as info:
        data.load(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message and "\r" not in message
    assert message.startswith(f"{path}: ")
    assert "expected" in message and "found" in message
    for part in expected:
        assert part in message, message


def test_plain_file_passes_the_malformed_harness(tmp_path, demos):
    # Guards MALFORMED: the unmodified raw arrays must load, so each case fails only for its own defect.
    _write_plain(_raw(demos), tmp_path / "ok.npz")
    assert data.load(tmp_path / "ok.npz").num_steps == 6


# --- CLI -----------------------------------------------------------------------------------------------------------


def _cli(*args):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, "-m", "mairl_jax.data", *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)


def test_cli_inspect_good_and_bad_file(tmp_path, demos):
    good = tmp_path / "good.npz"
    data.save(good, demos)
    out = _cli("inspect", good)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 1
    assert json.loads(lines[0]) == json.loads(json.dumps(data.summary(demos)))

    bad = tmp_path / "bad.npz"
    _write_truncated(_raw(demos), bad)
    out = _cli("inspect", bad)
    assert out.returncode == 2
    assert out.stdout == ""
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(bad) in lines[0]
    assert "Traceback" not in out.stderr


def test_cli_unknown_env_is_one_line_error(tmp_path, demos, capsys):
    # In-process (main() is what __main__ runs): a third interpreter start would cost seconds of jax import.
    good = tmp_path / "good.npz"
    data.save(good, demos)
    assert data_cli.main(["inspect", str(good), "--env", "no-such-env"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --env 'no-such-env'")


# --- discrete envs: one-hot actions ----------------------------------------------------------------------------


def _one_hot_demos(rows: np.ndarray) -> data.Demonstrations:
    """Two episodes (2 and 3 steps) of 4-d obs with the given act rows [5, 3]."""
    obs = [np.zeros((3, 4), np.float32), np.ones((4, 4), np.float32)]
    return data.from_episodes("discrete_toy", [(obs[0], rows[:2], np.zeros(2, np.float32), False),
                                               (obs[1], rows[2:], np.zeros(3, np.float32), False)])


@pytest.mark.parametrize("bad_row, shown", [([0.5, 0.5, 0.0], "0.5"), ([0.0, 0.0, 0.0], "0."),
                                            ([1.0, 1.0, 0.0], "1."), ([2.0, 0.0, 0.0], "2.")])
def test_discrete_demos_need_one_hot_actions(tmp_path, bad_row, shown):
    rows = np.eye(3, dtype=np.float32)[[0, 1, 2, 1, 0]]
    path = tmp_path / "d.npz"
    data.save(path, _one_hot_demos(rows))
    assert data.load(path, act_dim=3, discrete=True).num_steps == 5  # valid one-hot rows pass
    rows[3] = bad_row  # episode 1, its row 1
    data.save(path, _one_hot_demos(rows))
    assert data.load(path).num_steps == 5  # a continuous env takes any finite action
    with pytest.raises(data.DemoError) as err:
        data.load(path, act_dim=3, discrete=True)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: episode 1, field 'act': expected one-hot rows of length 3")
    assert "row 3 (row 1 of the episode)" in msg and shown in msg


def test_cli_inspect_checks_one_hot_for_a_discrete_env(tmp_path, capsys):
    from envs import gridworld as gw

    env = gw.make_gridworld()
    episodes = gw.sample_episodes(gw.expert_policy(env), env, 0, 2, 4)
    good = data.from_episodes("gridworld", episodes)
    data.save(tmp_path / "good.npz", good)
    assert data_cli.main(["inspect", str(tmp_path / "good.npz"), "--env", "gridworld"]) == 0
    act = good.act.copy()
    act[5] = 0.2  # a soft action: every entry 0.2
    data.save(tmp_path / "soft.npz", data.Demonstrations("gridworld", good.obs, act, good.rew, good.ep_len,
                                                         good.terminated))
    capsys.readouterr()
    assert data_cli.main(["inspect", str(tmp_path / "soft.npz"), "--env", "gridworld"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "episode 1, field 'act': expected one-hot rows of length 5" in lines[0]
