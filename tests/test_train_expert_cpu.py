"""experiments/train_expert_cpu.py: the native MuJoCo simulator against the brax MJX env, PPO pieces, any env, --tiny.

The native-vs-MJX comparison runs MJX in float64 (JAX_ENABLE_X64=1, in a subprocess so that this pytest process
keeps float32): from the same (qpos, qvel) with the same actions the two engines then agree to float rounding
over 30 steps, so a tight tolerance catches any modelling slip (substeps, dt, reward terms, the stale
body positions brax reads after mjx.step, obs layout, reset quaternion normalisation, solver options). In
float32 MJX the trajectories separate after ~10-20 steps: halfcheetah is chaotic and a 1e-6 perturbation of
qpos grows at the same rate in the native engine alone; the --tiny test checks the float32 case where it is
meaningful, one step at a time over the MJX-recorded transitions.

Ant: brax's mjx ant uses 1 Newton iteration with 4 line-search steps, where MJX's and MuJoCo C's partial solves
differ (rounding-level agreement for a few steps, then O(1) apart at a contact change); with a converged solver
(50 iterations on both sides) they agree to rounding over 50 steps with terminations, which is what the slow ant
test checks.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import SLOW

pytest.importorskip("jax")
pytest.importorskip("brax")
pytest.importorskip("mujoco")

from conftest import ROOT, cli_env  # noqa: E402
from experiments import train_expert_cpu as tec  # noqa: E402

# float64 MJX vs float64 MuJoCo C, native obs cast to float32 (|obs| <= ~30: rounding <= 2e-6). Measured over
# 30-50 steps: obs <= 2.1e-6, reward <= 1.1e-7 (halfcheetah); any modelling error is >= 1e-2.
TOL_X64 = 1e-4
# float32 MJX, one step from each recorded state: float32 rounding of the state plus the solver warmstart
# (not in the obs; zero on the native side). Measured max ~2e-5 with |obs| <= ~3 (tiny) .. ~20 (experts).
TOL_ONE_STEP_F32 = 1e-3


def _check_sim(env_name: str, steps: int, iterations: int | None = None) -> dict:
    args = [sys.executable, "-m", "experiments.train_expert_cpu", "--env", env_name, "--check-sim", str(steps)]
    if iterations is not None:
        args += ["--check-iterations", str(iterations)]
    proc = subprocess.run(args, cwd=ROOT, env=dict(cli_env(), JAX_ENABLE_X64="1"), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["x64"] and res["steps"] == steps and len(res["obs_err"]) == steps + 1
    return res


# Slow-only, for the CI budget: the same envs.native_mujoco.match_mjx on halfcheetah (and ant) is in CI through
# tests/test_native_mujoco.py::test_matches_mjx_float64; this case adds only the script's --check-sim wrapper.
@SLOW
def test_native_matches_mjx_halfcheetah():
    res = _check_sim("halfcheetah", 30)
    assert max(res["obs_err"]) < TOL_X64, res["obs_err"]
    assert max(res["rew_err"]) < TOL_X64, res["rew_err"]
    assert res["rew_abs_max"] > 0.1 and res["obs_abs_max"] > 1.0  # the comparison is not vacuous
    assert sum(res["done_mismatch"]) == 0 and res["dones"] == 0  # halfcheetah never terminates


@SLOW
def test_native_matches_mjx_ant_converged_solver():
    res = _check_sim("ant", 30, iterations=50)
    assert max(res["obs_err"]) < TOL_X64, res["obs_err"]
    assert max(res["rew_err"]) < TOL_X64, res["rew_err"]
    assert sum(res["done_mismatch"]) == 0


def test_native_env_semantics():
    sim = tec.NativeVecEnv("halfcheetah", 3, episode_length=4, seed=0)
    assert (sim.obs_dim, sim.act_dim, sim.n_frames) == (17, 6, 5) and abs(sim.dt - 0.05) < 1e-6
    obs0 = sim._obs()
    assert obs0.shape == (3, 17) and np.abs(obs0[:, :8]).max() <= 0.1 + 1e-6  # init_q + U(-0.1, 0.1)
    a = np.full((3, 6), 0.5)
    for t in range(4):
        obs, r, term, trunc, next_obs = sim.step(a)
        assert not term.any() and r.dtype == np.float32
        if t < 3:
            assert not trunc.any() and np.array_equal(obs, next_obs)
    assert trunc.all() and (sim.t == 0).all()  # time limit: truncation, fresh episodes
    assert not np.allclose(obs, next_obs) and np.abs(obs[:, :8]).max() <= 0.1 + 1e-6
    # Quaternions are normalised on reset (mjx.forward does it; MuJoCo's mj_forward does not).
    ant = tec.NativeVecEnv("ant", 2, seed=0)
    quat = ant._qpos[:, 3:7]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    assert ant.model.opt.iterations == 1 and ant.model.opt.ls_iterations == 4  # brax's mjx ant options


def test_gae_matches_reference():
    """The PPO's GAE (mairl_jax.baselines.ppo.gae) against the explicit sum, terminations stopping it."""
    import jax

    from mairl_jax.baselines import ppo

    rng = np.random.default_rng(0)
    T, N, g, lam = 7, 3, 0.9, 0.8
    rew, val, nval = (rng.standard_normal((T, N)) for _ in range(3))
    done = (rng.uniform(size=(T, N)) < 0.3).astype(float)
    with jax.enable_x64(True):  # float64 throughout: compared to 1e-10
        adv, ret = (np.asarray(x) for x in ppo.gae(rew, val, nval, done, np.zeros_like(done), g, lam))
    ref = np.zeros((T, N))
    for n in range(N):
        for t in range(T):
            a, w = 0.0, 1.0
            for k in range(t, T):
                a += w * (rew[k, n] + g * nval[k, n] * (1 - done[k, n]) - val[k, n])
                if done[k, n]:
                    break
                w *= g * lam
            ref[t, n] = a
    np.testing.assert_allclose(adv, ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ret, ref + val)


def test_running_mean_std():
    x = np.random.default_rng(1).standard_normal((1000, 4)) * [1, 2, 3, 4] + [5, 6, 7, 8]
    rms = tec.RunningMeanStd((4,))
    for chunk in np.split(x, 10):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(rms.var, x.var(0), rtol=1e-3)


def test_every_registered_env_is_taken_with_the_same_defaults():
    from envs import registry

    for name in registry.names():
        assert tec.parse_args(["--env", name]).env == [name]
    with pytest.raises(SystemExit):
        tec.parse_args(["--env", "no-such-env"])
    configs = {name: tec.ppo_config(tec.parse_args(["--env", name])) for name in ("ant", "gridworld", "ur5_grasp")}
    assert len(set(configs.values())) == 1  # nothing keyed by the env's name
    # Pure-JAX envs train and record on themselves; envs that take a backend train natively, record on MJX.
    assert type(tec.make_env("gridworld", "train", 20)).__name__ == "GridWorld"
    assert type(tec.make_env("pointmass", "train", 20)).__name__ == "PointMass"
    assert isinstance(tec.make_env("halfcheetah", "train", 20), tec.NativeEnv)


@SLOW  # ~60 s: PPO, evaluation and recording compiled for a pure-JAX env (one-hot actions)
def test_tiny_end_to_end_on_gridworld(tmp_path):
    from mairl_jax import data

    assert tec.main(["--env", "gridworld", "--tiny", "--out-dir", str(tmp_path)]) == 0
    demos = data.load(tmp_path / "gridworld.npz", obs_dim=25, act_dim=5, env="gridworld", discrete=True)
    assert demos.num_episodes == 2 and demos.ep_len.tolist() == [20, 20]
    meta = json.loads((tmp_path / "gridworld_meta.json").read_text())
    assert meta["env"] == "gridworld" and "skipped" in meta["sim_check_one_step"] and meta["html_file"] is None
    np.testing.assert_allclose(meta["expert_return"]["mean"], demos.returns().mean(), rtol=1e-5, atol=1e-4)
    blob = tec.load_params(meta["params_file"])
    assert blob["env"] == "gridworld" and blob["policy_config"]["hidden"] == tec.PPOConfig().hidden


@SLOW  # 66 s of the CI budget: the whole expert script (PPO, MJX recording, meta); its pieces are tested above
def test_tiny_end_to_end(tmp_path):
    from mairl_jax import data

    proc = subprocess.run([sys.executable, "-m", "experiments.train_expert_cpu", "--env", "halfcheetah", "--tiny",
                           "--out-dir", str(tmp_path)], cwd=ROOT, env=cli_env(), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    demos = data.load(tmp_path / "halfcheetah.npz", obs_dim=17, act_dim=6, env="halfcheetah")
    assert demos.num_episodes == 2 and demos.ep_len.tolist() == [20, 20] and not demos.terminated.any()
    meta = json.loads((tmp_path / "halfcheetah_meta.json").read_text())
    # The keys experiments/train_expert.py writes (mairl_jax.run.runner and table2 read expert/random_return).
    for k in ("env", "backend", "expert_return", "random_return", "episodes", "episode_length", "demo_file",
              "demo_file_bytes", "params_file", "html_file", "ppo", "eval_curve", "wall_s", "device", "versions",
              "tiny", "seed"):
        assert k in meta, k
    for k in ("expert_return", "random_return"):
        assert {"mean", "std", "min", "max", "mean_length", "terminated", "episodes"} <= set(meta[k])
        assert np.isfinite(meta[k]["mean"]) and np.isfinite(meta[k]["std"]) and meta[k]["episodes"] == 2
    np.testing.assert_allclose(meta["expert_return"]["mean"], demos.returns().mean(), rtol=1e-5, atol=1e-4)
    assert meta["trained_on"] == "cpu" and "native MuJoCo" in meta["train_simulator"] and meta["tiny"]
    assert meta["ppo"]["trained_steps"] >= meta["ppo"]["num_timesteps"] and not meta["ppo"]["stopped_early"]
    check = meta["sim_check_one_step"]
    assert check["transitions"] == 40 and check["max_abs"] < TOL_ONE_STEP_F32, check
    blob = tec.load_params(meta["params_file"])
    assert blob["env"] == "halfcheetah" and blob["norm"]["obs_mean"].shape == (17,)
    assert np.all(blob["norm"]["obs_std"] > 0)
