"""Every env that `--list-envs` names, end to end as a user runs it: `make expert ENV=<name>` (the CPU expert
trainer, experiments/train_expert_cpu.py, with --tiny) writes demonstrations and a meta file, and the CLI trains a
tiny MAIRL on those demonstrations (`--preset tiny --demos FILE`).

Parametrized over envs.registry.names() at collection time, so a newly registered env is covered without an edit here.
Both steps run in subprocesses with the CLI's environment (conftest.cli_env: CPU, the shared compilation cache; the
MJX recorders at XLA's default optimisation level, _expert_env). Cost: each env compiles the PPO trainer, the recorder
and a MAIRL harness, tens of seconds of XLA compile per env (minutes for the big MJX models), so every case is SLOW
(runs with MAIRL_SLOW_TESTS=1) except the cheapest one, gridworld (pure JAX, one-hot actions), which runs in CI and
exercises both steps.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, SLOW, cli_command, cli_env, default_opt_env
from envs import registry

CI_ENV = "gridworld"  # the one case the CI suite runs
TINY_EPISODES, TINY_MAX_LEN = 2, 20  # experiments.train_expert_cpu --tiny: 2 demo episodes of at most 20 steps


def _run(args: list[str], env: dict | None = None, timeout: int = 1200) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=ROOT, env=env or cli_env(), capture_output=True, text=True, timeout=timeout)


def _expert_env(name: str) -> dict:
    """The expert trainer's environment. Where it records on MJX (an env that takes a backend) it runs at XLA's
    default optimisation level, as `make expert` does: MJX programs built at the suite's cheapest level run so slowly
    that pusher's tiny recording passed 20 minutes (85 s in all at the default level, 2-core CPU)."""
    return default_opt_env() if "backend" in registry.info(name).options else cli_env()


def _spec(name: str):
    """The env's EnvSpec as the CLI builds the env (dims only; brax envs are built on the native engine, cheap)."""
    kw = {"backend": "native"} if "backend" in registry.info(name).options else {}
    return registry.make(name, **kw).spec


@pytest.mark.parametrize("name", [n if n == CI_ENV else pytest.param(n, marks=SLOW) for n in registry.names()])
def test_expert_then_tiny_mairl(name, tmp_path):
    from mairl_jax import data

    experts = tmp_path / "experts"
    proc = _run([sys.executable, "-m", "experiments.train_expert_cpu", "--env", name, "--tiny", "--no-html",
                 "--out-dir", str(experts)], env=_expert_env(name))
    assert proc.returncode == 0, f"expert trainer failed on {name}:\n{proc.stderr[-4000:]}"

    spec = _spec(name)
    demos_path = experts / f"{name}.npz"
    demos = data.load(demos_path, obs_dim=spec.obs_dim, act_dim=spec.act_dim, env=name, discrete=spec.discrete)
    assert demos.num_episodes == TINY_EPISODES
    assert all(1 <= n <= min(TINY_MAX_LEN, spec.episode_length) for n in demos.ep_len.tolist()), demos.ep_len
    meta = json.loads((experts / f"{name}_meta.json").read_text())
    assert meta["env"] == name and meta["tiny"]
    for k in ("expert_return", "random_return"):
        assert np.isfinite(meta[k]["mean"]) and np.isfinite(meta[k]["std"]), (k, meta[k])
        assert meta[k]["episodes"] == TINY_EPISODES, (k, meta[k])
    np.testing.assert_allclose(meta["expert_return"]["mean"], demos.returns().mean(), rtol=1e-5, atol=1e-4)

    run_dir = tmp_path / "run"
    proc = _run(cli_command("--env", name, "--preset", "tiny", "--demos", str(demos_path), "--seed", "0",
                            "--run-dir", str(run_dir)))
    assert proc.returncode == 0, f"tiny MAIRL failed on {name}:\n{proc.stderr[-4000:]}"
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["env"] == name and s["algo"] == "mairl" and s["nonfinite_updates"] == 0, s
    assert s["demos_digest"] == data.digest(demos), s
    for k in ("return_mean", "return_mean_action", "expert_return", "random_return"):
        assert np.isfinite(s[k]), (k, s)
