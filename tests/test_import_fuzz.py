"""Damaged foreign demonstrations never crash `python -m mairl_jax.data import`: 30 copies each of a small imitation
(arrow, HuggingFace `datasets` directory) and Minari (HDF5) source with 16 random bytes flipped (fixed seed) are each
refused with exit 2 and exactly one `error:` line naming the source, or accepted with valid data; no traceback, no
crash (decoding runs in a child process: a segfault in the reader is one line too)."""
import json

import numpy as np
import pytest

from mairl_jax import data
from mairl_jax.data import cli as data_cli
from mairl_jax.data import importers

COPIES, FLIPS = 30, 16
OBS, ACT = 6, 2  # pointmass


def _trajectories(seed=0, lengths=(40, 45, 30, 48)):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(n + 1, OBS)).astype(np.float32), rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
             rng.normal(size=n).astype(np.float32)) for n in lengths]


def _write_arrow(path):
    """imitation's datasets directory (rows: obs, acts, infos, terminal, rews), via `datasets`."""
    datasets = pytest.importorskip("datasets")
    trajs = _trajectories()
    infos = [['{}'] * (len(a) - 1) + ['{"TimeLimit.truncated": %s}' % ("true" if i else "false")]
             for i, (_, a, _) in enumerate(trajs)]
    datasets.Dataset.from_dict(dict(obs=[o for o, _, _ in trajs], acts=[a for _, a, _ in trajs], infos=infos,
                                    terminal=[True] * len(trajs), rews=[r for _, _, r in trajs])).save_to_disk(str(path))
    return path / "data-00000-of-00001.arrow"


def _write_hdf5(path):
    """A Minari main_data.hdf5 (episode_<i>: observations, actions, rewards, terminations, truncations), via h5py."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as f:
        f.attrs["total_episodes"] = 4
        for i, (o, a, r) in enumerate(_trajectories(seed=1)):
            g = f.create_group(f"episode_{i}")
            ends = np.zeros(len(a), bool)
            ends[-1] = True
            for k, v in dict(observations=o, actions=a, rewards=r, terminations=ends, truncations=ends & (i == 0)).items():
                g.create_dataset(k, data=v)
    return path


def _flip(data_bytes: bytes, rng) -> bytes:
    """FLIPS distinct random positions XORed with a random non-zero byte."""
    b = bytearray(data_bytes)
    for pos in rng.choice(len(b), FLIPS, replace=False):
        b[pos] ^= int(rng.integers(1, 256))
    return bytes(b)


def _outcome(kind, src, named, out, capsys):
    """'accepted' | 'refused', asserting the contract of each; named: the path the error line must contain."""
    capsys.readouterr()  # drop what writing the source printed (datasets' progress bars)
    rc = data_cli.main(["import", kind, str(src), str(out), "--env", "pointmass", "--terminal", "truncation"]
                   if kind == "imitation" else ["import", kind, str(src), str(out), "--env", "pointmass"])
    io = capsys.readouterr()
    assert "Traceback" not in io.err and rc in (0, 2), io.err
    lines = io.err.strip().splitlines()
    if rc == 2:
        assert len(lines) == 1 and lines[0].startswith("error: ") and str(named) in lines[0], io.err
        assert not out.exists()
        return "refused"
    assert all(line.startswith(("note: ", "warning: ")) for line in lines), io.err
    demos = data.load(out, obs_dim=OBS, act_dim=ACT, env="pointmass")  # valid by our rules, finite
    assert np.abs(demos.obs).max() <= importers.MAX_ABS and json.loads(io.out)["episodes"] == demos.num_episodes
    return "accepted"


def _fuzz(kind, pristine: bytes, target, src, named, tmp_path, capsys):
    rng = np.random.default_rng(20261222)
    counts = {"accepted": 0, "refused": 0}
    for k in range(COPIES):
        target.write_bytes(_flip(pristine, rng))
        out = tmp_path / f"out{k}.npz"
        counts[_outcome(kind, src, named, out, capsys)] += 1
        out.unlink(missing_ok=True)
    assert sum(counts.values()) == COPIES
    return counts


def test_byte_flipped_arrow_datasets_are_refused_in_one_line_or_valid(tmp_path, capsys):
    src = tmp_path / "hf"
    arrow = _write_arrow(src)
    pristine = arrow.read_bytes()
    assert _outcome("imitation", src, src, tmp_path / "ok.npz", capsys) == "accepted"
    counts = _fuzz("imitation", pristine, arrow, src, src, tmp_path, capsys)
    assert counts["refused"] > 0, counts


def test_byte_flipped_hdf5_files_are_refused_in_one_line_or_valid(tmp_path, capsys):
    src = _write_hdf5(tmp_path / "main_data.hdf5")
    pristine = src.read_bytes()
    assert _outcome("minari", src, src, tmp_path / "ok.npz", capsys) == "accepted"
    counts = _fuzz("minari", pristine, src, src, src, tmp_path, capsys)
    assert counts["refused"] > 0, counts


def test_empty_and_truncated_sources_name_the_file(tmp_path, capsys):
    src = tmp_path / "hf"
    arrow = _write_arrow(src)
    full = arrow.read_bytes()
    for content in (b"", full[: len(full) // 2]):
        arrow.write_bytes(content)
        assert _outcome("imitation", src, src, tmp_path / "o.npz", capsys) == "refused"
    h5 = _write_hdf5(tmp_path / "main_data.hdf5")
    full = h5.read_bytes()
    for content in (b"", full[: len(full) // 2]):
        h5.write_bytes(content)
        assert _outcome("minari", h5, h5, tmp_path / "o.npz", capsys) == "refused"


def test_a_crashing_reader_is_one_line(tmp_path, capsys, monkeypatch):
    """A reader library that segfaults (pyarrow did on some damaged files) is reported, not inherited."""
    stubs = tmp_path / "stubs" / "pyarrow"
    stubs.mkdir(parents=True)
    (stubs / "__init__.py").write_text("import os, signal\nos.kill(os.getpid(), signal.SIGSEGV)\n")
    monkeypatch.setenv("PYTHONPATH", str(stubs.parent))
    src = tmp_path / "hf"
    src.mkdir()
    (src / "data-00000-of-00001.arrow").write_bytes(b"\0" * 64)
    rc = data_cli.main(["import", "imitation", str(src), str(tmp_path / "o.npz"), "--env", "pointmass"])
    err = capsys.readouterr().err
    assert rc == 2 and err == f"error: cannot read {src}: the reader crashed (signal 11, SIGSEGV)\n"


def test_the_real_process_prints_one_line_and_exits_2(tmp_path):
    """The CLI as users run it: no traceback or library chatter around the one error line, nothing on stdout."""
    import subprocess
    import sys

    src = _write_hdf5(tmp_path / "main_data.hdf5")
    src.write_bytes(src.read_bytes()[:300])  # truncated
    out = tmp_path / "o.npz"
    proc = subprocess.run([sys.executable, "-m", "mairl_jax.data", "import", "minari", str(src), str(out),
                           "--env", "pointmass"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: cannot read {src}: "), proc.stderr
    assert not out.exists()
