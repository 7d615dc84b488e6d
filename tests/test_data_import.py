"""Converters from imitation / Minari demonstrations to our npz (mairl_jax/data_import.py), on small files written
here in those libraries' layouts; `datasets` and `h5py` are stood in for by tiny fakes where they are not installed."""
import importlib.util
import json
import pickle
import sys
import types

import numpy as np
import pytest

from mairl_jax import data, data_import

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
    rc = data.main(["import", *argv])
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
    rc, _ = _run(["imitation", str(src), str(out), "--env", "pointmass", "--terminal", "termination"], capsys)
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
    assert "obs" in _run(cases["obs_dim"], capsys)[1].err and not out.exists()


def _fake_datasets(monkeypatch, rows_by_dir):
    """A stand-in for HuggingFace `datasets`: load_from_disk(dir) -> the rows imitation saved (one per trajectory)."""
    fake = types.ModuleType("datasets")
    fake.load_from_disk = lambda path: rows_by_dir[str(path)]
    monkeypatch.setitem(sys.modules, "datasets", fake)


def test_imitation_datasets_directory_reads_time_limits_from_the_infos(tmp_path, capsys, monkeypatch):
    src, out = tmp_path / "hf", tmp_path / "demos.npz"
    src.mkdir()
    trajs = _trajectories(lengths=(4, 6))
    # jsonpickle strings as imitation writes them; the first episode hit the time limit, the second terminated.
    infos = [['{}'] * 3 + ['{"TimeLimit.truncated": true, "terminal_observation": {"py/object": "numpy.ndarray"}}'],
             ['{}'] * 5 + ['{"TimeLimit.truncated": false}']]
    rows = [{"obs": o.tolist(), "acts": a.tolist(), "infos": inf, "terminal": True, "rews": r.tolist()}
            for (o, a, r), inf in zip(trajs, infos)]
    _fake_datasets(monkeypatch, {str(src): rows})
    rc, io = _run(["imitation", str(src), str(out), "--env", "pointmass"], capsys)
    assert rc == 0, io.err
    demos = data.load(out, env="pointmass")
    assert demos.terminated.tolist() == [False, True] and demos.ep_len.tolist() == [4, 6]
    np.testing.assert_allclose(demos.episode(1)[0], trajs[1][0])


def test_missing_optional_packages_are_named_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "datasets", None)  # import fails as if not installed
    monkeypatch.setitem(sys.modules, "h5py", None)
    (tmp_path / "hf").mkdir()
    (tmp_path / "mn" / "data").mkdir(parents=True)
    (tmp_path / "mn" / "data" / "main_data.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n")
    for argv, package in ((["imitation", str(tmp_path / "hf")], "datasets"), (["minari", str(tmp_path / "mn")], "h5py")):
        rc, io = _run([*argv, str(tmp_path / "o.npz"), "--env", "pointmass"], capsys)
        assert rc == 2 and f"'{package}' package" in io.err and len(io.err.strip().splitlines()) == 1


class _FakeH5:
    """h5py.File over an npz whose keys are 'episode_<i>/<field>': groups and datasets as Minari writes them."""

    def __init__(self, path, mode="r"):
        with np.load(path) as z:
            self._groups = {}
            for key in z.files:
                group, field = key.split("/")
                self._groups.setdefault(group, {})[field] = z[key]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def keys(self):
        return self._groups.keys()

    def __getitem__(self, name):
        return self._groups[name]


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
    assert demos.terminated.tolist() == [True, False, False]  # a time limit wins: not a terminal state
    for i, ep in enumerate(episodes):
        np.testing.assert_array_equal(demos.episode(i)[0], ep["observations"])
        np.testing.assert_array_equal(demos.episode(i)[1], ep["actions"])


def test_minari_hdf5_layout(tmp_path, capsys, monkeypatch):
    episodes = _minari_episodes()
    root = tmp_path / "pointmass-expert-v0" / "data"
    root.mkdir(parents=True)
    flat = {f"episode_{i}/{k}": v for i, ep in enumerate(episodes) for k, v in ep.items()}
    with open(root / "main_data.hdf5", "wb") as f:  # same layout, npz bytes: read by the fake h5py below
        np.savez(f, **flat)
    monkeypatch.setitem(sys.modules, "h5py", types.SimpleNamespace(File=_FakeH5))
    out = tmp_path / "demos.npz"
    rc, io = _run(["minari", str(tmp_path / "pointmass-expert-v0"), str(out), "--env", "pointmass"], capsys)
    assert rc == 0, io.err
    _check_minari(data.load(out, env="pointmass"), episodes)


@pytest.mark.skipif(importlib.util.find_spec("h5py") is None, reason="h5py not installed: the fake-h5py test covers the layout")
def test_minari_real_hdf5_file(tmp_path, capsys):
    import h5py

    episodes = _minari_episodes(seed=3)
    path = tmp_path / "main_data.hdf5"
    with h5py.File(path, "w") as f:
        for i, ep in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            for k, v in ep.items():
                g.create_dataset(k, data=v)
    out = tmp_path / "demos.npz"
    rc, io = _run(["minari", str(path), str(out), "--env", "pointmass"], capsys)
    assert rc == 0, io.err
    _check_minari(data.load(out), episodes)
