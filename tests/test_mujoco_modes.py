"""Tiny MAIRL on the brax envs in each gradient mode: finite losses and gradients, a checkpoint written.

Demonstrations are random arrays of the env's sizes (this checks the plumbing, not learning). The model and
imagined modes run on the native MuJoCo backend, as `--backend auto` does on a CPU (compiling MAIRL's update
over MJX took ~240 CPU-s a case); the sim mode needs MJX and compiles at XLA's cheapest optimisation level.
"""
import dataclasses

import jax
import numpy as np
import pytest

from conftest import SLOW

pytest.importorskip("brax")

from conftest import FAST_COMPILE  # noqa: E402
from envs import registry  # noqa: E402
from mairl_jax import data  # noqa: E402
from mairl_jax.store.checkpoint import CheckpointStore  # noqa: E402
from mairl_jax.config import preset_config  # noqa: E402
from mairl_jax.core.trainer import Mairl  # noqa: E402


def _fake_expert(spec, episodes=2, steps=10, seed=0):
    rng = np.random.default_rng(seed)
    eps = [(rng.normal(size=(steps + 1, spec.obs_dim)).astype(np.float32),
            rng.uniform(-0.9, 0.9, size=(steps, spec.act_dim)).astype(np.float32),
            np.zeros(steps, np.float32), False) for _ in range(episodes)]
    return data.to_transitions(data.from_episodes(spec.name, eps))


# ant-sim compiles MAIRL's update through the MJX step's VJP: ~230 CPU-s even at XLA's cheapest level, and
# ant-imagined ~50 CPU-s, so the fast suite runs the sim and imagined modes on the pure-JAX pointmass (the same
# trainer path) and the brax cases only slow: MAIRL's model mode on a brax env through the native engine is in CI
# as tests/test_ur5.py::test_tiny_mairl_run_through_the_cli (ur5_reach, the CLI end to end).
CASES = [pytest.param("halfcheetah", "model", marks=SLOW), pytest.param("ant", "imagined", marks=SLOW),
         pytest.param("ant", "sim", marks=SLOW), ("pointmass", "sim"), ("pointmass", "imagined")]


@pytest.mark.parametrize("env_name,gradient", CASES, ids=["halfcheetah-model", "ant-imagined", "ant-sim",
                                                            "pointmass-sim", "pointmass-imagined"])
def test_tiny_mode_runs_finite_and_checkpoints(env_name, gradient, tmp_path):
    cfg = preset_config(env_name, "tiny")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, gradient=gradient, warmup_iters=0,
                                                             horizon=4, truncation=2 if gradient == "sim" else 0))
    sim = gradient == "sim"
    env = registry.make(env_name, differentiable=True) if sim else registry.make(env_name, backend="native")
    assert env.spec.differentiable or not sim
    expert = _fake_expert(env.spec)
    algo = Mairl(cfg, env)
    state = algo.init(jax.random.PRNGKey(0), expert)
    update = jax.jit(algo.update, compiler_options=FAST_COMPILE if sim else None)
    for _ in range(2):
        state, m = update(state, expert)
    m = {k: float(v) for k, v in m.items()}
    for k in ("disc_loss", "dyn_loss", "policy_loss", "grad_norm"):
        assert np.isfinite(m[k]), (k, m)
    assert m["grad_norm"] > 0 and m["policy_updated"] == 1.0 and m["nonfinite"] == 0
    # the expert term, on by MAIRL's continuous preset, in every gradient mode (sim's loss adds it on its own path)
    assert cfg.policy.expert_term_weight == 1.0 and np.isfinite(m["expert_term"]) and m["expert_term"] > 0
    store = CheckpointStore(tmp_path / "ckpt")
    store.save(int(state.iteration), state)
    assert store.steps() == [2]
