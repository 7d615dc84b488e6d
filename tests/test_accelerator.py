"""The accelerator configuration and start-up (issue: the GPU must learn faster than the CPU).

- the `gpu` preset's shapes and update counts (many envs, one gradient segment per iteration, U shares that
  divide N, evaluation every few chunks) and that the CLI picks it on an accelerator;
- the evaluation schedule and the rows between evaluations;
- the persistent compilation cache: a second run of the same tiny configuration loads every program from disk
  (no cache miss), and `--compile-cache off` writes nothing;
- experiments.bench_throughput prints each figure as `name: value` and a JSON record with the cost-model pieces.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import SLOW
from mairl_jax import cli
from mairl_jax.run import compile_cache, loop
from mairl_jax.config import TrainConfig, preset_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("env", ["halfcheetah", "ant", "pointmass", "ur5_grasp"])
def test_gpu_preset_shapes(env):
    cfg = preset_config(env, "gpu")
    t, p = cfg.train, cfg.policy
    assert t.num_envs >= 1024 and t.horizon <= 20 and t.truncation == t.horizon
    assert t.num_envs % p.updates_per_iter == 0 and p.updates_per_iter > preset_config(env, "cpu").policy.updates_per_iter
    assert t.buffer_size % t.num_envs == 0 and t.iterations % t.iters_per_chunk == 0
    assert cfg.disc.batch >= 2048 and cfg.dynamics.batch >= 2048 and t.eval_every > 1
    assert cfg.dynamics.updates_per_iter >= 10 and cfg.disc.updates_per_iter >= 2


def test_auto_preset_follows_the_device(monkeypatch):
    import jax

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert cli.auto_preset("halfcheetah") == "gpu" and cli.auto_preset("gridworld") == "paper"
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert cli.auto_preset("halfcheetah") == "cpu"


def test_eval_schedule_and_rows_without_scores():
    t = TrainConfig(iterations=100, iters_per_chunk=10, eval_every=3)
    due = [it for it in range(10, 101, 10) if loop.eval_due(t, it)]
    assert due == [30, 60, 90, 100]
    row = loop.metrics_row(10, 400, {"disc_loss": [0.5, 0.4]}, None, 1.0, {})
    assert "return_mean" not in row and row["disc_loss"] == pytest.approx(0.4)
    row = loop.metrics_row(30, 1200, {}, ([1.0, 3.0], [4.0]), 2.0, {})
    assert row["return_mean"] == 2.0 and row["return_mean_action"] == 4.0


def test_compile_cache_flag_parsing(tmp_path, monkeypatch):
    assert compile_cache.pop_flag(["--env", "x", "--compile-cache", "off"]) == (["--env", "x"], "off")
    assert compile_cache.pop_flag(["--compile-cache=/d", "--seed", "1"]) == (["--seed", "1"], "/d")
    with pytest.raises(ValueError):
        compile_cache.pop_flag(["--compile-cache"])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("MAIRL_COMPILE_CACHE", raising=False)
    assert compile_cache.default_dir() == tmp_path / "mairl_jax" / "xla"


_WORKER = """
import json, sys
import jax
counts = {"hits": 0, "misses": 0}
def listen(event, **kw):
    if event == "/jax/compilation_cache/cache_hits": counts["hits"] += 1
    if event == "/jax/compilation_cache/cache_misses": counts["misses"] += 1
jax.monitoring.register_event_listener(listen)
from mairl_jax import cli
code = cli.main(sys.argv[1:])
print("COUNTS " + json.dumps(counts), flush=True)
sys.exit(code)
"""


def _run_counted(tmp_path, run_dir: str, cache: str, *extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(JAX_PLATFORMS="cpu", JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    argv = ["--env", "gridworld", "--preset", "tiny", "--train.iterations", "20", "--train.eval-episodes", "8",
            "--run-dir", str(tmp_path / run_dir), "--compile-cache", cache, *extra]
    out = subprocess.run([sys.executable, "-c", _WORKER, *argv], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    line = [l for l in out.stdout.splitlines() if l.startswith("COUNTS ")][-1]
    return json.loads(line[len("COUNTS "):])


def test_second_run_loads_every_program_from_the_cache(tmp_path):
    cache = tmp_path / "xla"
    first = _run_counted(tmp_path, "a", str(cache))
    assert first["misses"] > 0 and any(cache.iterdir())
    second = _run_counted(tmp_path, "b", str(cache))  # same config, another run dir: nothing to compile
    assert second["misses"] == 0 and second["hits"] >= first["misses"], (first, second)
    # `off` is algorithm-independent (compile_cache.enable, before any algorithm is built): BC, the cheapest
    # training loop to compile, whose programs would count misses (min compile time 0) were a cache on
    off = _run_counted(tmp_path, "c", "off", "--algo", "bc", "--train.iters-per-chunk", "10")
    assert off["hits"] == 0 and off["misses"] == 0


@SLOW  # ~50 CPU-s: the benchmark script end to end (its numbers are docs/RESULTS.md's, never a pass/fail gate)
def test_bench_throughput_prints_each_figure(tmp_path):
    out = tmp_path / "bench.json"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-m", "experiments.bench_throughput", "--env", "pointmass", "--preset",
                           "tiny", "--chunks", "1", "--out", str(out)], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [l for l in proc.stdout.splitlines() if ": " in l and not l.startswith("{")]
    names = [l.split(":", 1)[0] for l in lines]
    for name in ("device", "sim_compile_s", "sim_steps_per_s", "chunk_compile_s", "iter_s", "train_steps_per_s",
                 "throughput_ratio", "part_collect_s", "part_dynamics_s", "part_disc_s", "part_policy_s",
                 "parts_sum_s", "part_eval_s", "eval_per_iter_s"):
        assert name in names, (name, names)
    assert names.index("sim_steps_per_s") < names.index("chunk_compile_s") < names.index("iter_s")  # as measured
    rec = json.loads(out.read_text())
    assert rec["num_envs"] == 4 and rec["sim_steps_per_s"] > 0 and rec["iter_s"] > 0
    assert rec["parts_sum_s"] == pytest.approx(sum(rec[f"part_{p}_s"] for p in ("collect", "dynamics", "disc", "policy")))
