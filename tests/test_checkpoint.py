"""Tests for mairl_jax.store.checkpoint: digests, atomic saves, retention, fallback, configs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mairl_jax.store.checkpoint import CheckpointError, CheckpointStore, CheckpointWarning, CheckpointWriteError
from mairl_jax.store.digest import state_digest
from mairl_jax.store.rundir import ConfigMismatchError, check_config, write_config

# A failed orbax restore (the damage tests cause them on purpose) abandons
# reads that finish later on TensorStore threads and report through
# sys.unraisablehook, often during a later test. The store silences what it
# can; the rest is orbax-internal noise, not a failure of this module.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@flax.struct.dataclass
class TrainState:
    params: dict
    opt_state: optax.OptState
    buffer: np.ndarray
    key: jax.Array
    step: int


@flax.struct.dataclass
class WithStatic:
    x: jax.Array
    fn: object = flax.struct.field(pytree_node=False)


def make_state(seed: int, step: int = 0) -> TrainState:
    """A small but realistic training state; different seeds give different values."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
    params = {
        "policy": {"w": jax.random.normal(k1, (8, 4)), "b": jnp.zeros(4)},
        "reward": {"w": jax.random.normal(k2, (4, 1)).astype(jnp.bfloat16)},
    }
    opt_state = optax.adam(1e-3).init(params)
    # Take one optimizer step so mu/nu/count are not all zeros.
    grads = jax.tree_util.tree_map(jnp.ones_like, params)
    _, opt_state = optax.adam(1e-3).update(grads, opt_state, params)
    # Random floats do not compress, so the buffer is the largest file on disk.
    buffer = np.random.default_rng(seed).standard_normal((512, 8)).astype(np.float32)
    return TrainState(params, opt_state, buffer, k3, step)


def make_target() -> TrainState:
    """A state of the same structure with other values, as a fresh run would build."""
    return make_state(seed=999)


def checkpoint_warnings(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, CheckpointWarning)]


def files_in(path: Path) -> list[Path]:
    return [Path(r) / f for r, _, fs in os.walk(path) for f in fs]


def largest_file(step_dir: Path) -> Path:
    return max(files_in(step_dir / "state"), key=lambda p: p.stat().st_size)


@pytest.fixture
def store(tmp_path):
    s = CheckpointStore(tmp_path / "ckpt", max_to_keep=3)
    yield s
    s.close()


# ---------------------------------------------------------------- digest


def test_digest_same_for_equal_states_and_across_leaf_kinds():
    a, b = make_state(1), make_state(1)
    assert state_digest(a) == state_digest(b)
    # Leaves pulled to the host hash like the device arrays they came from.
    assert state_digest(jax.device_get(a)) == state_digest(a)


def test_digest_changes_with_any_single_element():
    state = make_state(1)
    base = state_digest(state)
    leaves, treedef = jax.tree_util.tree_flatten(state)
    for i, leaf in enumerate(leaves):
        arr = np.array(leaf)
        flat = arr.reshape(-1)
        if arr.dtype == np.uint32 or np.issubdtype(arr.dtype, np.integer):
            flat[-1] = flat[-1] + 1
        else:
            flat[-1] = flat[-1] + 1.0
        changed = list(leaves)
        changed[i] = arr if isinstance(leaf, np.ndarray) else jnp.asarray(arr)
        if isinstance(leaf, int):
            changed[i] = leaf + 1
        assert state_digest(jax.tree_util.tree_unflatten(treedef, changed)) != base, f"leaf {i}"


def test_digest_covers_dtype_shape_and_structure():
    x = np.arange(6, dtype=np.int32)
    assert state_digest(x) != state_digest(x.astype(np.uint32))
    assert state_digest(x) != state_digest(x.reshape(2, 3))
    assert state_digest({"a": x}) != state_digest({"b": x})


def test_digest_ignores_memory_addresses_in_static_fields():
    def make_fn():
        def apply(x):
            return x
        return apply

    # Two live closures have distinct addresses in their repr, as a static
    # apply_fn does across processes; the digest must not depend on them.
    f1, f2 = make_fn(), make_fn()
    assert repr(f1) != repr(f2)
    assert state_digest(WithStatic(jnp.ones(3), f1)) == state_digest(WithStatic(jnp.ones(3), f2))


# ---------------------------------------------------------------- round trip


def test_round_trip_preserves_digest_types_and_dtypes(tmp_path):
    state = make_state(1, step=7)
    with CheckpointStore(tmp_path / "ckpt") as s:
        s.save(7, state, metrics={"return": np.float32(1.5)}, score=1.5)
    # A new store, as after a restart, restoring into a differently valued target.
    with CheckpointStore(tmp_path / "ckpt") as s:
        step, restored = s.restore_latest(make_target())
    assert step == 7
    assert type(restored) is TrainState
    assert state_digest(restored) == state_digest(state)
    assert restored.key.dtype == jnp.uint32 and restored.key.shape == (2,)
    assert restored.params["reward"]["w"].dtype == jnp.bfloat16
    assert isinstance(restored.buffer, np.ndarray) and restored.buffer.dtype == np.float32
    assert type(restored.step) is int and restored.step == 7
    assert isinstance(restored.opt_state[0], optax.ScaleByAdamState)
    meta = json.loads((tmp_path / "ckpt" / "step_7" / "meta.json").read_text())
    assert meta["digest"] == state_digest(state) and meta["metrics"] == {"return": 1.5}


def test_restore_into_abstract_target(store):
    state = make_state(1)
    store.save(1, state)
    target = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype) if isinstance(x, jax.Array) else x, make_target()
    )
    restored = store.restore(1, target)
    assert state_digest(restored) == state_digest(state)


SAVE_SHARDED = """
import sys
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from mairl_jax.store.checkpoint import CheckpointStore
mesh = Mesh(np.array(jax.devices()), ("d",))
state = {"x": jax.device_put(jnp.arange(8.0), NamedSharding(mesh, P("d"))),
         "key": jax.device_put(jax.random.PRNGKey(3), jax.devices()[1])}
with CheckpointStore(sys.argv[1]) as s:
    s.save(1, state)
"""


def test_restore_on_one_cpu_of_tree_saved_on_other_devices(tmp_path):
    # Saved by another process whose arrays live on devices this process does
    # not have (a 2-device mesh and device 1), as a GPU run would leave them.
    xla_flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=xla_flags)
    subprocess.run([sys.executable, "-c", SAVE_SHARDED, str(tmp_path / "ckpt")], env=env, check=True)
    assert len(jax.devices()) == 1
    with CheckpointStore(tmp_path / "ckpt") as s:
        step, restored = s.restore_latest({"x": jnp.zeros(8), "key": jax.random.PRNGKey(0)})
    assert step == 1
    np.testing.assert_array_equal(restored["x"], np.arange(8.0, dtype=np.float32))
    assert restored["key"].dtype == jnp.uint32
    np.testing.assert_array_equal(restored["key"], np.asarray(jax.random.PRNGKey(3)))


def test_restore_rejects_target_with_other_dtype(store):
    store.save(1, make_state(1))
    target = make_target().replace(buffer=np.zeros((512, 8), np.float64))
    with pytest.raises(CheckpointError, match="step 1"):
        store.restore(1, target)


def test_save_leaves_no_threads_running(store, monkeypatch):
    import mairl_jax.store.checkpoint as ckpt

    before = set(threading.enumerate())
    seen_at_sidecar = []
    write = ckpt._atomic_write_text

    def spy(path, text):
        # The sidecar is written right after the orbax save: by then every
        # thread of that save must be gone (later fsyncs would hide a leak).
        seen_at_sidecar.extend(t.name for t in threading.enumerate() if t not in before)
        write(path, text)

    monkeypatch.setattr(ckpt, "_atomic_write_text", spy)
    store.save(1, make_state(1))
    assert seen_at_sidecar == []
    assert [t.name for t in threading.enumerate() if t not in before] == []


# ---------------------------------------------------------------- retention and steps


def test_retention_keeps_last_two_plus_best(tmp_path):
    with CheckpointStore(tmp_path / "ckpt", max_to_keep=2, keep_best=True) as s:
        state = make_state(1)
        for step, score in zip([1, 2, 3, 4, 5], [5, 1, 9, 2, 3]):
            s.save(step, state, score=score)
        assert s.steps() == [3, 4, 5]
        assert s.best_step() == 3
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["step_3", "step_4", "step_5"]


def test_retention_without_keep_best(tmp_path):
    with CheckpointStore(tmp_path / "ckpt", max_to_keep=2, keep_best=False) as s:
        for step, score in zip([1, 2, 3, 4, 5], [5, 1, 9, 2, 3]):
            s.save(step, make_state(1), score=score)
        assert s.steps() == [4, 5]


def test_steps_must_strictly_increase(tmp_path):
    with CheckpointStore(tmp_path / "ckpt") as s:
        s.save(2, make_state(1))
        for bad in (2, 1):
            with pytest.raises(CheckpointError, match="latest step is 2"):
                s.save(bad, make_state(1))
    # The rule holds for a new store on the same directory too (read from disk).
    with CheckpointStore(tmp_path / "ckpt") as s:
        with pytest.raises(CheckpointError):
            s.save(2, make_state(1))
        s.save(3, make_state(1))
        assert s.steps() == [2, 3]


# ---------------------------------------------------------------- fallback on damage


def flip_bytes(step_dir: Path) -> None:
    path = largest_file(step_dir)
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    for i in range(mid, min(mid + 64, len(data))):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def truncate(step_dir: Path) -> None:
    path = largest_file(step_dir)
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)


def delete_sidecar(step_dir: Path) -> None:
    (step_dir / "meta.json").unlink()


def delete_largest_file(step_dir: Path) -> None:
    largest_file(step_dir).unlink()


def swap_in_other_state(step_dir: Path) -> None:
    # Orbax restores this without complaint; only the digest can notice.
    shutil.rmtree(step_dir / "state")
    shutil.copytree(step_dir.parent / "step_1" / "state", step_dir / "state")


DAMAGE = [flip_bytes, truncate, delete_sidecar, delete_largest_file, swap_in_other_state]


@pytest.mark.parametrize("damage", DAMAGE, ids=lambda f: f.__name__)
def test_damaged_newest_step_falls_back_to_previous(store, damage):
    s1, s2 = make_state(1, step=1), make_state(2, step=2)
    store.save(1, s1)
    store.save(2, s2)
    step2_dir = store.directory / "step_2"
    damage(step2_dir)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        result = store.restore_latest(make_target())
    assert result is not None
    step, restored = result
    assert step == 1
    assert state_digest(restored) == state_digest(s1)
    msgs = checkpoint_warnings(record)
    assert any("step 2" in m and str(step2_dir) in m for m in msgs), msgs
    assert all("\n" not in m for m in msgs)
    # The bad step is set aside, so the resumed run can save step 2 again.
    assert store.steps() == [1]
    store.save(2, s2)
    assert store.restore_latest(make_target())[0] == 2


def test_restore_specific_step_raises_on_damage(store):
    store.save(1, make_state(1))
    store.save(2, make_state(2))
    flip_bytes(store.directory / "step_2")
    assert state_digest(store.restore(1, make_target())) == state_digest(make_state(1))
    with pytest.raises(CheckpointError, match="step 2"):
        store.restore(2, make_target())
    with pytest.raises(CheckpointError, match="step 9"):
        store.restore(9, make_target())


def test_all_steps_bad_raises_naming_directory(store):
    store.save(1, make_state(1))
    store.save(2, make_state(2))
    truncate(store.directory / "step_1")
    delete_sidecar(store.directory / "step_2")
    with pytest.warns(CheckpointWarning):
        with pytest.raises(CheckpointError, match=str(store.directory)):
            store.restore_latest(make_target())
    # Nothing is set aside when there is nothing to resume from.
    assert store.steps() == [1, 2]


def test_no_checkpoint_returns_none(store):
    assert store.steps() == []
    assert store.restore_latest(make_target()) is None
    assert store.best_step() is None


# ---------------------------------------------------------------- unfinished saves


def test_unfinished_saves_are_ignored_and_cleaned(store):
    s1 = make_state(1)
    store.save(1, s1)
    root = store.directory
    # What a crash leaves: our staging dir (orbax done, not yet renamed) and an
    # orbax temporary dir without its commit, plus a half-deleted step.
    shutil.copytree(root / "step_1", root / ".staging-step_2-0123456789ab")
    (root / "step_3.orbax-checkpoint-tmp-1700000000").mkdir()
    (root / "step_3.orbax-checkpoint-tmp-1700000000" / "_METADATA").write_text("{")
    shutil.copytree(root / "step_1", root / ".trash-step_0-0123456789ab")
    assert store.steps() == [1]
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        step, restored = store.restore_latest(make_target())
    assert step == 1 and state_digest(restored) == state_digest(s1)
    msgs = checkpoint_warnings(record)
    assert len(msgs) == 1 and "unfinished" in msgs[0] and str(root) in msgs[0], msgs
    assert sorted(p.name for p in root.iterdir()) == ["step_1"]


def test_failed_save_leaves_no_step(store, monkeypatch):
    store.save(1, make_state(1))

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("mairl_jax.store.checkpoint._atomic_write_text", crash)
    with pytest.raises(CheckpointWriteError, match="saving step 2 .* failed: OSError: disk full .step 1 stays the resume point"):
        store.save(2, make_state(2))
    assert store.steps() == [1]
    assert sorted(p.name for p in store.directory.iterdir()) == ["step_1"]


@pytest.mark.parametrize("where", ["orbax", "sidecar"])
def test_full_disk_is_one_line_and_the_previous_step_stays(store, monkeypatch, capfd, where):
    """ENOSPC in the orbax write or in the sidecar: one line (no orbax traceback logged), nothing half-written,
    step 1 still restores."""
    import errno

    import mairl_jax.store.checkpoint as ckpt
    from mairl_jax.store.orbax_tree import TreeCheckpointer

    store.save(1, make_state(1))
    capfd.readouterr()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    if where == "orbax":
        monkeypatch.setattr(TreeCheckpointer, "save", full)
    else:
        monkeypatch.setattr(ckpt, "_atomic_write_text", full)
    with pytest.raises(CheckpointWriteError) as info:
        store.save(2, make_state(2))
    msg = str(info.value)
    assert "\n" not in msg and "No space left on device" in msg and "step 1 stays the resume point" in msg, msg
    assert "Traceback" not in capfd.readouterr().err
    assert sorted(p.name for p in store.directory.iterdir()) == ["step_1"]
    monkeypatch.undo()
    assert state_digest(store.restore_latest(make_target())[1]) == state_digest(make_state(1))


def test_read_only_store_skips_a_damaged_step_without_touching_anything(store):
    store.save(1, make_state(1))
    store.save(2, make_state(2))
    flip_bytes(store.directory / "step_2")
    (store.directory / ".staging-step_3-0123456789ab").mkdir()  # a crashed save's leftover
    before = sorted(str(p) for p in store.directory.rglob("*"))
    with CheckpointStore(store.directory, read_only=True) as ro:
        with pytest.warns(CheckpointWarning, match="step 2"):
            step, restored = ro.restore_latest(make_target())
        with pytest.raises(CheckpointError, match="read-only"):
            ro.save(3, make_state(3))
    assert step == 1 and state_digest(restored) == state_digest(make_state(1))
    assert sorted(str(p) for p in store.directory.rglob("*")) == before  # nothing renamed, cleaned or created
    assert CheckpointStore(store.directory.parent / "absent", read_only=True).restore_latest(make_target()) is None
    assert not (store.directory.parent / "absent").exists()


# ---------------------------------------------------------------- config


CONFIG = {"env": "gridworld", "seed": 0, "policy": {"hidden": 32, "layers": (2, 2)}, "lr": 3e-4}


def test_write_config_format(tmp_path):
    write_config(tmp_path, CONFIG)
    text = (tmp_path / "config.json").read_text()
    assert text == json.dumps(CONFIG, sort_keys=True, indent=2) + "\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.json"]


def test_check_config_passes_on_equal_or_absent(tmp_path):
    check_config(tmp_path, CONFIG)  # no config.json yet
    write_config(tmp_path, CONFIG)
    check_config(tmp_path, dict(CONFIG))  # tuples vs lists: equal after JSON


def test_check_config_reports_every_changed_key(tmp_path):
    write_config(tmp_path, CONFIG)
    new = {"env": "halfcheetah", "seed": 0, "policy": {"hidden": 64, "layers": [2, 2]}, "batch": 256}
    with pytest.raises(ConfigMismatchError) as info:
        check_config(tmp_path, new)
    msg = str(info.value)
    assert msg.startswith(f"run dir {tmp_path} was made with another config (use --force-new to start over):\n")
    lines = msg.splitlines()[1:]
    assert lines == [
        "  batch: missing -> 256",
        "  env: gridworld -> halfcheetah",
        "  lr: 0.0003 -> missing",
        "  policy.hidden: 32 -> 64",
    ]


def test_check_config_counts_a_key_the_file_predates_as_its_default(tmp_path):
    write_config(tmp_path, CONFIG)
    check_config(tmp_path, {**CONFIG, "critic": {"kind": "none"}}, missing_as={"critic.kind": "none"})
    with pytest.raises(ConfigMismatchError, match="critic.kind: none -> td_lambda"):
        check_config(tmp_path, {**CONFIG, "critic": {"kind": "td_lambda"}}, missing_as={"critic.kind": "none"})
    # a default for a key the record itself leaves out (a sweep's record has no seed) is no change either
    raised = check_config(tmp_path, {**CONFIG, "lr": 1e-3}, ("lr",), missing_as={"seed_of_the_record": 0})
    assert raised == {"lr": (3e-4, 1e-3)}


def test_a_run_dir_made_before_the_critic_section_is_taken_as_the_same_config(tmp_path):
    from mairl_jax.config import preset_config
    from mairl_jax.store.rundir import prepare_run_dir, run_record

    cfg = preset_config("gridworld", "tiny", run_dir=str(tmp_path))
    old = run_record(cfg)
    del old["critic"]
    write_config(tmp_path, old)
    prepare_run_dir(cfg)  # no ConfigMismatchError
    assert "critic" in json.loads((tmp_path / "config.json").read_text())


def test_zero_size_leaves_round_trip(tmp_path):
    # brax states hold empty arrays (e.g. pipeline_state.act [N, 0]); Orbax alone refuses to save them.
    from mairl_jax.store.checkpoint import CheckpointStore
    from mairl_jax.store.digest import state_digest
    state = {"empty": jnp.zeros((4, 0)), "x": jnp.arange(3.0)}
    store = CheckpointStore(tmp_path / "c")
    store.save(1, state)
    step, restored = store.restore_latest({"empty": jnp.zeros((4, 0)), "x": jnp.zeros(3)})
    assert step == 1 and restored["empty"].shape == (4, 0)
    assert state_digest(restored) == state_digest(state)


def _record(iterations: int) -> dict:
    return {"env": "gridworld", "train": {"iterations": iterations, "iters_per_chunk": 5}}


def _prepare(run_dir: Path, iterations: int):
    from mairl_jax.store.rundir import EXTENDABLE, prepare_dir

    return prepare_dir(run_dir, _record(iterations), False, extendable=EXTENDABLE)


def test_an_extend_killed_before_its_first_checkpoint_is_undone_at_the_next_start(tmp_path, capsys):
    """The on-disk state a SIGKILL right after an extend's config.json rewrite leaves (tests/test_run_extend.py
    kills a real process there): the original command is accepted again, config.json put back."""
    from mairl_jax.store.rundir import EXTENDING, release

    rows = lambda: [json.loads(line)["iteration"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    _prepare(tmp_path, 10)
    original = (tmp_path / "config.json").read_bytes()
    (tmp_path / "checkpoints" / "step_10").mkdir(parents=True)
    _prepare(tmp_path, 20)  # extend: config.json says 20 -- "killed" here, before any checkpoint past 10
    assert json.loads((tmp_path / "config.json").read_text())["train"]["iterations"] == 20
    assert json.loads((tmp_path / EXTENDING).read_text()) == {"iterations": 10, "config": _record(10)}
    # a row the extension wrote before its first checkpoint (checkpoint_every > 1): dropped with the extend
    (tmp_path / "metrics.jsonl").write_text('{"iteration": 10}\n{"iteration": 15}\n')
    _prepare(tmp_path, 10)  # the original command: accepted, the run as it was before the extend
    assert (tmp_path / "config.json").read_bytes() == original and not (tmp_path / EXTENDING).exists()
    assert rows() == [10]
    _prepare(tmp_path, 20)  # and the extended one still extends
    assert "train.iterations 10 -> 20" in capsys.readouterr().out
    # once the extension saved a checkpoint past 10 it stands: the original command is another config again
    (tmp_path / "checkpoints" / "step_15").mkdir()
    with pytest.raises(ConfigMismatchError, match="train.iterations: 20 -> 10"):
        _prepare(tmp_path, 10)
    assert not (tmp_path / EXTENDING).exists()
    _prepare(tmp_path, 20)
    release(tmp_path)


def test_an_unreadable_extend_record_is_dropped_and_config_json_stands(tmp_path):
    from mairl_jax.store.rundir import EXTENDING, release

    _prepare(tmp_path, 20)
    (tmp_path / EXTENDING).write_text("{torn")
    with pytest.raises(ConfigMismatchError, match="train.iterations: 20 -> 10"):
        _prepare(tmp_path, 10)
    assert not (tmp_path / EXTENDING).exists()
    release(tmp_path)


def test_a_failed_run_that_settled_a_killed_extend_puts_its_record_back(tmp_path):
    """cli.RunDirGuard's rollback restores the extend record with the config.json it belongs to (else a run that
    settled the record and then failed would leave the raised count without its record)."""
    from mairl_jax.cli import RunDirGuard
    from mairl_jax.store.rundir import EXTENDING, release

    _prepare(tmp_path, 10)
    _prepare(tmp_path, 20)  # "killed" here
    before = {name: (tmp_path / name).read_bytes() for name in ("config.json", EXTENDING)}
    guard = RunDirGuard(tmp_path)
    _prepare(tmp_path, 10)  # settles the record ...
    assert not (tmp_path / EXTENDING).exists()
    guard.rollback()  # ... and fails before its first checkpoint
    assert {name: (tmp_path / name).read_bytes() for name in before} == before
    _prepare(tmp_path, 10)
    release(tmp_path)
