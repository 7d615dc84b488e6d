"""mairl_jax.run.memory's second check: the compiled training chunk's own account (XLA's temporaries included),
refused in one line before it first runs (`check_compiled`); unit cases on fake analyses, one tiny GridWorld
run through the CLI on a device made small (memory.device_bytes patched)."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from _fs import tree
from conftest import SLOW
from mairl_jax import cli
from mairl_jax.run import memory

MB = 10**6


class _Compiled:
    """A jax.stages.Compiled as check_compiled sees it: memory_analysis() -> `stats` (or raises it)."""

    def __init__(self, stats):
        self.stats = stats

    def memory_analysis(self):
        if isinstance(self.stats, Exception):
            raise self.stats
        return self.stats


def _stats(arguments=0, outputs=0, temp=0, alias=0):
    """The fields of a jaxlib CompiledMemoryStats that the check reads (bytes)."""
    return SimpleNamespace(argument_size_in_bytes=arguments, output_size_in_bytes=outputs,
                           temp_size_in_bytes=temp, alias_size_in_bytes=alias, generated_code_size_in_bytes=0)


def test_a_compiled_program_that_fits_passes_and_one_that_does_not_is_one_line():
    fits = _Compiled(_stats(arguments=4 * MB, outputs=2 * MB, temp=3 * MB))  # 9 MB
    memory.check_compiled(fits, available=(9 * MB, "test device"))
    with pytest.raises(memory.DoesNotFit) as info:
        memory.check_compiled(fits, available=(9 * MB - 1, "test device"))
    message = str(info.value)
    assert isinstance(info.value, ValueError) and "\n" not in message  # the CLI's one line, exit 2
    assert message.startswith("the training chunk needs 9.0 MB once compiled (arguments 4.0 MB, outputs 2.0 MB, "
                              "XLA temporaries 3.0 MB) but the device has 9.0 MB (test device); lower --train.")


def test_donated_arguments_are_counted_once():
    # the sweep donates its state: the outputs that alias it take no memory of their own
    donated = _Compiled(_stats(arguments=4 * MB, outputs=4 * MB, temp=1 * MB, alias=4 * MB))
    assert memory.compiled_bytes(donated)["total"] == 5 * MB
    memory.check_compiled(donated, available=(5 * MB, "test device"))


@pytest.mark.parametrize("stats", [None, NotImplementedError("no analysis"), SimpleNamespace(), []],
                         ids=["none", "raises", "no-fields", "empty-list"])
def test_no_memory_analysis_is_no_check(stats):
    assert memory.compiled_bytes(_Compiled(stats)) is None
    memory.check_compiled(_Compiled(stats), available=(1, "test device"))


def test_several_device_programs_the_largest_decides():
    both = _Compiled([_stats(arguments=MB), None, _stats(arguments=3 * MB, temp=MB)])
    assert memory.compiled_bytes(both)["total"] == 4 * MB


def test_a_real_compiled_program_reports_its_temporaries():
    """What jax gives on this backend (CPU: host memory stats): the sizes check_compiled adds up."""
    import jax
    import jax.numpy as jnp

    x = jnp.ones((64, 64), jnp.float32)
    compiled = jax.jit(lambda a: (jnp.sin(a) @ a).sum(0)).lower(x).compile()
    sizes = memory.compiled_bytes(compiled)
    if sizes is None:
        pytest.skip(f"{jax.default_backend()} gives no memory analysis")
    assert sizes["arguments"] == x.nbytes and sizes["outputs"] == 64 * 4 and sizes["total"] > x.nbytes


def test_a_chunk_too_big_once_compiled_is_refused_before_it_runs_and_leaves_nothing(tmp_path, capsys,
                                                                                   monkeypatch):
    """The device is made just big enough for memory.check's bound (the first check passes) and smaller than
    the compiled chunk with XLA's temporaries: one line, exit 2, no chunk ran, the run dir as it was."""
    args = ["--env", "gridworld", "--preset", "tiny", "--train.iterations", "10", "--train.iters-per-chunk", "10",
            "--train.eval-episodes", "20", "--run-dir", str(tmp_path / "run")]
    cfg = cli.parse(args)
    bound = sum(p.bytes for p in memory.parts(cfg, memory.spec_dims(cfg)))
    (tmp_path / "run").mkdir()
    before = tree(tmp_path)
    # the tiny chunk's arguments alone (its parameters, optimiser state, buffer) are several times the bound
    monkeypatch.setattr(memory, "device_bytes", lambda: (2 * bound, "test device"))
    code = cli.main(args)
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.startswith("error: the training chunk needs ") and err.count("\n") == 1, err
    assert f"the device has {memory.show(2 * bound)} (test device)" in err
    assert "it/s" not in out  # no chunk ran (Progress prints after each)
    assert tree(tmp_path) == before


def test_the_sweeps_compiled_step_goes_through_the_same_check(monkeypatch):
    """SeedSweep.compiled_step calls check_compiled on what it compiled (a stand-in chunk: compiling the real
    vmapped one costs ~10 s on a cold cache; the slow test below runs a real sweep)."""
    import jax
    import jax.numpy as jnp

    from mairl_jax.sweep.program import SeedSweep

    sweep = SeedSweep.__new__(SeedSweep)  # only what compiled_step reads
    sweep.chunk = jax.jit(lambda state, data: (state * data, {"loss": state.sum(0)}))
    sweep.expert = jnp.ones((8,), jnp.float32)
    state = jnp.ones((2, 8), jnp.float32)
    monkeypatch.setattr(memory, "device_bytes", lambda: (10**9, "test device"))
    step, _ = sweep.compiled_step(state)
    assert float(step(state)[0].sum()) == 16.0
    monkeypatch.setattr(memory, "device_bytes", lambda: (8, "test device"))
    if memory.compiled_bytes(jax.jit(lambda x: x + 1).lower(state).compile()) is None:
        pytest.skip(f"{jax.default_backend()} gives no memory analysis")
    with pytest.raises(memory.DoesNotFit, match=r"needs .* but the device has 8 B \(test device\)"):
        sweep.compiled_step(state)


@SLOW
def test_a_sweep_chunk_too_big_once_compiled_is_refused_before_it_runs(tmp_path, capsys, monkeypatch):
    """A real sweep (2 vmapped seeds) through sweep.main: one line, exit 2, nothing ran, nothing left."""
    from mairl_jax.sweep import command as sweep

    args = ["--env", "gridworld", "--preset", "tiny", "--train.iterations", "10", "--train.iters-per-chunk", "10",
            "--train.eval-episodes", "20"]
    cfg = cli.parse(args)
    bound = sum(p.bytes for p in memory.parts(cfg, memory.spec_dims(cfg), seeds=2))
    monkeypatch.setattr(memory, "device_bytes", lambda: (2 * bound, "test device"))
    code = sweep.main(["--seeds", "2", "--devices", "1", "--run-dir", str(tmp_path / "sweep"), *args])
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.startswith("error: the training chunk needs ") and err.count("\n") == 1, err
    assert "it/s" not in out and not (tmp_path / "sweep").exists()
