"""Converters from imitation / Minari demonstrations to our npz (mairl_jax/data/importers.py), on small files written
here in those libraries' layouts (with `datasets` / `h5py`; those tests skip where the packages are missing)."""
import json
import pickle

import numpy as np
import pytest

from mairl_jax import data
from mairl_jax.data import cli as data_cli
from mairl_jax.data import importers

OBS, ACT = 6, 2  # pointmass


def _trajectories(lengths=(5, 3), seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(n + 1, OBS)).astype(np.float32), rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
             rng.normal(size=n).astype(np.float32)) for n in lengths]


def _imitation_npz(path, trajs, terminal, rews=True):
    """imitation's old npz: trajectories concatenated, `indices` = split points of acts, infos an object array."""
    lengths = [len(a) for _, a, _ in trajs]
    arrays = dict(obs=np.concatenate([o for o, _, _ in trajs]), acts=np.concatenate([a for _, a, _ in trajs]),
                  infos=np.array([{} for _ in range(sum(lengths))], dtype=object), terminal=np.array(terminal),
                  indices=np.cumsum(lengths[:-1]))
    if rews:
        arrays["rews"] = np.concatenate([r for _, _, r in trajs])
    np.savez(path, **arrays)


def _run(argv, capsys):
    rc = data_cli.main(["import", *argv])
    return rc, capsys.readouterr()


def test_imitation_npz_round_trip_through_the_data_cli(tmp_path, capsys):
    trajs = _trajectories()
    src, out = tmp_path / "rollouts.npz", tmp_path / "demos.npz"
    _imitation_npz(src, trajs, terminal=[True, True])
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass", "--terminal", "truncation"], capsys)
    assert rc == 0, io.err
    assert json.loads(io.out)["episodes"] == 2 and json.loads(io.out)["steps"] == 8
    demos = data.load(out, obs_dim=OBS, act_dim=ACT, env="pointmass")
    for i, (o, a, r) in enumerate(trajs):
        got = demos.episode(i)
        np.testing.assert_array_equal(got[0], o), np.testing.assert_array_equal(got[1], a)
        np.testing.assert_array_equal(got[2], r)
    assert not demos.terminated.any()
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass", "--terminal", "termination"], capsys)
    assert rc == 2 and io.err.strip() == f"error: {out} exists; pass --overwrite to replace it"
    assert not data.load(out).terminated.any()  # untouched
    rc, _ = _run(["imitation", str(src), str(out), "--env", "pointmass", "--terminal", "termination", "--overwrite"],
                 capsys)
    assert rc == 0 and data.load(out).terminated.all()


def test_imitation_npz_needs_the_meaning_of_terminal_and_fills_missing_rewards(tmp_path, capsys):
    src, out = tmp_path / "rollouts.npz", tmp_path / "demos.npz"
    _imitation_npz(src, _trajectories(), terminal=[True, False], rews=False)
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass"], capsys)
    assert rc == 2 and io.err.startswith("error: ") and "--terminal" in io.err and len(io.err.strip().splitlines()) == 1
    assert not out.exists()
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass", "--terminal", "termination"], capsys)
    assert rc == 0 and "rew written as 0" in io.err
    demos = data.load(out)
    assert demos.terminated.tolist() == [True, False]  # a fragment (terminal False) is never a termination
    assert float(np.abs(demos.rew).sum()) == 0.0


def test_bad_sources_give_one_error_line(tmp_path, capsys):
    out = tmp_path / "demos.npz"
    pkl = tmp_path / "rollouts.pkl"
    pkl.write_bytes(pickle.dumps([1, 2, 3]))
    cases = {
        "pickle": ["imitation", str(pkl), str(out), "--env", "pointmass", "--terminal", "truncation"],
        "missing": ["imitation", str(tmp_path / "nope.npz"), str(out), "--env", "pointmass"],
    }
    bad_dim = tmp_path / "wide.npz"  # obs of 7 dims for a 6-dim env: our validation refuses it
    _imitation_npz(bad_dim, [(np.zeros((3, 7), np.float32), np.zeros((2, ACT), np.float32), np.zeros(2, np.float32))],
                   terminal=[True])
    cases["obs_dim"] = ["imitation", str(bad_dim), str(out), "--env", "pointmass", "--terminal", "truncation"]
    nan = tmp_path / "nan.npz"
    trajs = _trajectories(lengths=(4,))
    trajs[0][0][2, 1] = np.nan
    _imitation_npz(nan, trajs, terminal=[True])
    cases["nan"] = ["imitation", str(nan), str(out), "--env", "pointmass", "--terminal", "truncation"]
    cases["env"] = ["imitation", str(nan), str(out), "--env", "no_such_env", "--terminal", "truncation"]
    for name, argv in cases.items():
        rc, io = _run(argv, capsys)
        assert rc == 2, name
        lines = io.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (name, io.err)
        assert (argv[1] in lines[0]) if name != "env" else "--env 'no_such_env'" in lines[0], (name, lines)
    assert "obs" in _run(cases["obs_dim"], capsys)[1].err and not out.exists()
    empty = tmp_path / "empty_episode.npz"  # a trajectory of 0 steps: one observation, no action
    _imitation_npz(empty, [(np.zeros((1, OBS), np.float32), np.zeros((0, ACT), np.float32), np.zeros(0, np.float32)),
                           *_trajectories(lengths=(2,))], terminal=[True, True])
    rc, io = _run(["imitation", str(empty), str(out), "--env", "pointmass", "--terminal", "truncation"], capsys)
    assert rc == 2 and io.err.startswith(f"error: {empty}: episode 0, field 'ep_len'"), io.err


def _imitation_dir(path, trajs, infos, terminal=None):
    """imitation >= 1.0's HuggingFace datasets directory (as imitation.data.huggingface_utils writes it)."""
    datasets = pytest.importorskip("datasets")
    terminal = [True] * len(trajs) if terminal is None else terminal
    rows = dict(obs=[o for o, _, _ in trajs], acts=[a for _, a, _ in trajs], infos=infos, terminal=terminal,
                rews=[r for _, _, r in trajs])
    datasets.Dataset.from_dict(rows).save_to_disk(str(path))


def test_imitation_datasets_directory_reads_time_limits_from_the_infos(tmp_path, capsys):
    src, out = tmp_path / "hf", tmp_path / "demos.npz"
    trajs = _trajectories(lengths=(4, 6))
    # jsonpickle strings as imitation writes them; the first episode hit the time limit, the second terminated.
    infos = [['{}'] * 3 + ['{"TimeLimit.truncated": true, "terminal_observation": {"py/object": "numpy.ndarray"}}'],
             ['{}'] * 5 + ['{"TimeLimit.truncated": false}']]
    _imitation_dir(src, trajs, infos)
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass"], capsys)
    assert rc == 0, io.err
    demos = data.load(out, env="pointmass")
    assert demos.terminated.tolist() == [False, True] and demos.ep_len.tolist() == [4, 6]
    np.testing.assert_allclose(demos.episode(1)[0], trajs[1][0])


def _stub_packages(tmp_path, monkeypatch, body, *names):
    """Packages `names` whose import runs `body`, first on the reader child's PYTHONPATH."""
    stubs = tmp_path / "stubs"
    for name in names:
        (stubs / name).mkdir(parents=True)
        (stubs / name / "__init__.py").write_text(body)
    monkeypatch.setenv("PYTHONPATH", str(stubs))


def test_missing_optional_packages_are_named_in_one_line(tmp_path, capsys, monkeypatch):
    _stub_packages(tmp_path, monkeypatch, "raise ImportError('not installed')", "pyarrow", "h5py")
    (tmp_path / "hf").mkdir()
    (tmp_path / "hf" / "data-00000-of-00001.arrow").write_bytes(b"\xff" * 16)
    (tmp_path / "mn" / "data").mkdir(parents=True)
    (tmp_path / "mn" / "data" / "main_data.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n")
    for argv, package in ((["imitation", str(tmp_path / "hf")], "pyarrow"), (["minari", str(tmp_path / "mn")], "h5py")):
        rc, io = _run([*argv, str(tmp_path / "o.npz"), "--env", "pointmass"], capsys)
        assert rc == 2 and f"'{package}' package" in io.err and "mairl_jax[import]" in io.err
        assert len(io.err.strip().splitlines()) == 1 and argv[1] in io.err


def _minari_episodes(seed=0):
    """Three episodes: terminated, truncated (time limit), and terminated at the same step as truncated."""
    out = []
    for n, (term, trunc) in zip((5, 4, 3), ((1, 0), (0, 1), (1, 1))):
        o, a, r = _trajectories(lengths=(n,), seed=seed + n)[0]
        terminations, truncations = np.zeros(n, bool), np.zeros(n, bool)
        terminations[-1], truncations[-1] = term, trunc
        out.append(dict(observations=o, actions=a, rewards=r, terminations=terminations, truncations=truncations))
    return out


def _check_minari(demos, episodes):
    assert demos.ep_len.tolist() == [5, 4, 3]
    assert demos.terminated.tolist() == [True, False, True]  # terminated and truncated: a termination
    for i, ep in enumerate(episodes):
        np.testing.assert_array_equal(demos.episode(i)[0], ep["observations"])
        np.testing.assert_array_equal(demos.episode(i)[1], ep["actions"])


def _minari_hdf5(path, episodes, attrs=None):
    """A Minari HDF5 file: groups episode_<i> of datasets, root attrs (Minari 0.4 kept env_spec there)."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as f:
        f.attrs.update(attrs or {})
        for i, ep in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            for k, v in ep.items():
                g.create_dataset(k, data=v)
    return path


def _minari_dir(root, episodes, env_id=None):
    """A Minari >= 0.5 dataset directory: data/main_data.hdf5 and data/metadata.json (env_spec a JSON string)."""
    (root / "data").mkdir(parents=True)
    _minari_hdf5(root / "data" / "main_data.hdf5", episodes)
    meta = {"dataset_id": "test/pointmass-v0", "data_format": "hdf5", "total_episodes": len(episodes)}
    if env_id:
        meta["env_spec"] = json.dumps({"id": env_id, "entry_point": "gymnasium.envs.mujoco:Env", "kwargs": {}})
    (root / "data" / "metadata.json").write_text(json.dumps(meta))
    return root


def test_minari_real_hdf5_file(tmp_path, capsys):
    episodes = _minari_episodes(seed=3)
    path = _minari_hdf5(tmp_path / "main_data.hdf5", episodes)
    out = tmp_path / "demos.npz"
    rc, io = _run(["minari", str(path), str(out), "--env", "pointmass"], capsys)
    assert rc == 0, io.err
    _check_minari(data.load(out), episodes)


def test_minari_terminated_and_truncated_is_a_termination_and_early_ends_are_refused(tmp_path, capsys):
    episodes = _minari_episodes()
    src = _minari_dir(tmp_path / "ds", episodes)
    rc, io = _run(["minari", str(src), str(tmp_path / "a.npz"), "--env", "pointmass"], capsys)
    assert rc == 0, io.err
    assert data.load(tmp_path / "a.npz").terminated.tolist()[2] is True
    episodes[1]["truncations"][1] = True  # ends in the middle: not an episode as Minari writes them
    bad = _minari_hdf5(tmp_path / "bad.hdf5", episodes)
    rc, io = _run(["minari", str(bad), str(tmp_path / "b.npz"), "--env", "pointmass"], capsys)
    assert rc == 2 and len(io.err.strip().splitlines()) == 1 and "episode_1" in io.err and str(bad) in io.err
    assert not (tmp_path / "b.npz").exists()


def test_the_source_env_id_must_be_the_env_unless_forced(tmp_path, capsys):
    assert importers.our_env_for("Walker2d-v4") == "walker2d"
    assert importers.our_env_for("mujoco/HalfCheetah-v5") == "halfcheetah"
    assert importers.our_env_for("InvertedDoublePendulum-v4") == "inverted_double_pendulum"
    assert importers.our_env_for("CartPole-v1") is None
    src = _minari_dir(tmp_path / "walker", _minari_episodes(), env_id="Walker2d-v4")
    out = tmp_path / "demos.npz"
    rc, io = _run(["minari", str(src), str(out), "--env", "pointmass"], capsys)
    lines = io.err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "'Walker2d-v4'" in lines[0] and "--force-env" in lines[0], io.err
    assert str(src) in lines[0] and not out.exists()
    rc, io = _run(["minari", str(src), str(out), "--env", "pointmass", "--force-env"], capsys)
    assert rc == 0, io.err
    old = tmp_path / "old.hdf5"  # Minari 0.4: env_spec in the file's attrs
    _minari_hdf5(old, _minari_episodes(), attrs={"env_spec": json.dumps({"id": "Hopper-v4"})})
    rc, io = _run(["minari", str(old), str(tmp_path / "o.npz"), "--env", "pointmass"], capsys)
    assert rc == 2 and "'Hopper-v4' (our 'hopper')" in io.err


def test_implausible_values_and_lengths_are_refused(tmp_path, capsys):
    episodes = _minari_episodes()
    episodes[1]["observations"][2, 3] = 3e9  # a flipped exponent byte
    rc, io = _run(["minari", str(_minari_hdf5(tmp_path / "big.hdf5", episodes)), str(tmp_path / "o.npz"),
                   "--env", "pointmass"], capsys)
    assert rc == 2 and "episode 1, field 'obs'" in io.err and "3e+09" in io.err and len(io.err.splitlines()) == 1
    long = _minari_episodes()
    n = 51  # pointmass's time limit is 50 steps
    o, a, r = _trajectories(lengths=(n,))[0]
    long[0] = dict(observations=o, actions=a, rewards=r, terminations=np.zeros(n, bool), truncations=np.eye(n)[-1] > 0)
    rc, io = _run(["minari", str(_minari_hdf5(tmp_path / "long.hdf5", long)), str(tmp_path / "o.npz"),
                   "--env", "pointmass"], capsys)
    assert rc == 2 and "episode 0, field 'ep_len'" in io.err and "51" in io.err and not (tmp_path / "o.npz").exists()


def test_write_errors_name_the_output_not_a_temp_file(tmp_path, capsys):
    src = tmp_path / "rollouts.npz"
    _imitation_npz(src, _trajectories(), terminal=[True, True])
    out = tmp_path / "no_such_dir" / "demos.npz"
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass", "--terminal", "truncation"], capsys)
    assert rc == 2 and io.err.strip() == f"error: cannot write {out}: No such file or directory"


def test_physics_check_table_for_envs_that_cannot_be_replayed():
    demos = data.from_episodes("ant", [(np.zeros((3, 27)), np.zeros((2, 8)), np.zeros(2), False)])
    line = importers.physics_check("src.hdf5", "ant", demos, "Ant-v4")
    assert line.startswith("warning: src.hdf5: physics not checked") and "Ant-v4" in line and "1 iteration" in line
    assert "\n" not in line
    assert importers.physics_check("src", "pointmass", demos, None) is None  # no gymnasium counterpart


def _halfcheetah_rollout(model, n_frames, episodes=3, steps=80, seed=0):
    """Demonstrations stepped in `model` with random actions; obs = (qpos[1:], qvel) as brax's halfcheetah."""
    import mujoco

    rng, d, eps = np.random.default_rng(seed), mujoco.MjData(model), []
    for _ in range(episodes):
        mujoco.mj_resetData(model, d)
        d.qpos[:] += rng.uniform(-0.1, 0.1, model.nq)
        obs, acts = [np.concatenate([d.qpos[1:], d.qvel])], []
        for _ in range(steps):
            acts.append(rng.uniform(-1, 1, model.nu))
            d.ctrl[:] = acts[-1]
            for _ in range(n_frames):
                mujoco.mj_step(model, d)
            obs.append(np.concatenate([d.qpos[1:], d.qvel]))
        eps.append((np.array(obs), np.array(acts), np.zeros(steps), False))
    return data.from_episodes("halfcheetah", eps)


def test_physics_replay_notes_our_own_dynamics_and_warns_on_others():
    mujoco = pytest.importorskip("mujoco")
    pytest.importorskip("brax")
    import copy

    ours = importers._native_model("halfcheetah")  # brax's model on the native engine, our solver options
    line = importers.physics_check("ours.hdf5", "halfcheetah", _halfcheetah_rollout(*ours), None, model=ours)
    assert line.startswith("note: ours.hdf5: 200 of 200 sampled transitions"), line
    heavy = copy.copy(ours[0])  # other physics: the torso twice as heavy (our halfcheetah_heavy variant's change)
    torso = mujoco.mj_name2id(heavy, mujoco.mjtObj.mjOBJ_BODY, "torso")
    heavy.body_mass[torso] *= 2
    heavy.body_inertia[torso] *= 2
    line = importers.physics_check("foreign.hdf5", "halfcheetah", _halfcheetah_rollout(heavy, ours[1]),
                                     "HalfCheetah-v4", model=ours)
    assert line.startswith("warning: foreign.hdf5: physics differ from our halfcheetah:"), line
    assert "HalfCheetah-v4" in line and "4 iterations" in line and "\n" not in line
