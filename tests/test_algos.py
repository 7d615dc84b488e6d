"""The algorithm registry (mairl_jax/algos.py): an algorithm is one module plus one registration.

The toy algorithm below ("uniform": a policy that acts uniformly at random and learns nothing) is this module
itself, registered by the fixture through `algos.register` alone; the CLI, validation, dispatch and the saved-run
reader then handle it like any built-in one.
"""
from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import pytest
from flax import struct

from mairl_jax import algos, cli
from mairl_jax.baselines.dispatch import Harness, run_loop, start

TOY = algos.AlgoInfo("uniform", __name__)  # learns no reward; its (empty) state is checkpointed like any other


# --- the toy algorithm: the two functions dispatch looks for in AlgoInfo.module ----------------------------------
@struct.dataclass
class UniformState:
    iteration: jax.Array  # [] int32
    env_steps: jax.Array  # [] int32, always 0 (it never interacts while "training")


def harness(cfg, env, expert) -> Harness:
    """A Harness whose chunk only counts iterations; actions are uniform one-hots (the mean action: the first)."""
    num_a, k = env.spec.act_dim, cfg.train.iters_per_chunk

    def chunk(state):
        return state.replace(iteration=state.iteration + k), {"return_mean": jnp.zeros(k)}

    def act_fn(state, deterministic):
        if deterministic:
            return lambda obs, key: jnp.zeros((obs.shape[0], num_a)).at[:, 0].set(1.0)
        return lambda obs, key: jax.nn.one_hot(jax.random.randint(key, obs.shape[:1], 0, num_a), num_a)

    return Harness(title="uniform", init=jax.jit(lambda key: UniformState(jnp.int32(0), jnp.int32(0))),
                   chunk=jax.jit(chunk), act_fn=act_fn)


def run(cfg) -> dict:
    """Writes the run directory through the shared host loop, as every baseline does."""
    cfg, env, demos, expert = start(cfg)
    return run_loop(cfg, env, demos, harness(cfg, env, expert))


# --- tests ---------------------------------------------------------------------------------------------------------
@pytest.fixture
def toy():
    """TOY registered for one test, then removed (the registry is process-wide)."""
    algos.register(TOY)
    yield TOY
    del algos.REGISTRY[TOY.name]


BASE = ["--env", "gridworld", "--preset", "tiny"]


def test_registered_toy_runs_through_the_cli(toy, tmp_path, capsys):
    run_dir = tmp_path / "uniform"
    code = cli.main([*BASE, "--algo", "uniform", "--run-dir", str(run_dir), "--train.iterations", "4",
                     "--train.iters-per-chunk", "2", "--train.checkpoint-every", "1", "--train.eval-episodes", "8"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["algo"] == "uniform" and summary["iterations"] == 4
    assert json.loads((run_dir / "config.json").read_text())["algo"] == "uniform"

    from mairl_jax.reuse import reward, saved_run

    assert saved_run.open_run(run_dir).step == 4  # the saved-run reader builds its template from the registry
    with pytest.raises(saved_run.RunDirError, match="uniform learns no reward"):
        reward.load(run_dir)


def test_registered_toy_is_in_help_and_refused_flags(toy, capsys):
    with pytest.raises(SystemExit):
        cli.parse([*BASE, "--help"])
    assert "uniform" in capsys.readouterr().out
    # not PATHWISE: the pathwise-only flags are refused for it, naming the algorithms that take them
    with pytest.raises(ValueError, match="only --algo mairl / mgail take a pathwise gradient; uniform ignores it"):
        cli.prepare([*BASE, "--algo", "uniform", "--train.gradient", "sim", "--run-dir", "unused"])


def test_register_refuses_a_taken_name():
    with pytest.raises(ValueError, match="already registered"):
        algos.register(algos.AlgoInfo("bc", __name__))


@pytest.mark.parametrize("name", algos.names())
def test_every_registered_name_is_accepted_by_the_parser(name):
    cfg = cli.parse([*BASE, "--algo", name])
    assert cfg.algo == name and cfg.run_dir == f"runs/gridworld-{name}-s0"


@pytest.mark.parametrize("entry", ["cli", "sweep"])
def test_unknown_algo_is_one_line_exit_2(entry, tmp_path, capsys):
    from mairl_jax.sweep import command as sweep

    main, extra = (cli.main, []) if entry == "cli" else (sweep.main, ["--seeds", "2"])
    code = main([*BASE, "--algo", "nope", "--run-dir", str(tmp_path / "run"), *extra])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == cli.EXIT_BAD_INPUT
    assert lines == [f"error: --algo nope: must be one of {', '.join(algos.names())}"]
    assert not (tmp_path / "run").exists()


def test_check_config_reads_the_registry(toy):
    """validate.FIELDS reads the registry when it checks: a registered name passes, any other is refused."""
    from mairl_jax import validate
    from mairl_jax.baselines import dispatch

    validate.check_config(dispatch.config_for("uniform", "gridworld", "tiny"))
    with pytest.raises(ValueError, match="^--algo nope: must be one of mairl, .*, uniform$"):
        validate.check_config(dataclasses.replace(dispatch.config_for("uniform", "gridworld", "tiny"), algo="nope"))
