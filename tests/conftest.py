"""Shared helpers: the session-wide persistent compilation cache; the CLI in a subprocess (as a user would)."""
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

ROOT = Path(__file__).resolve().parent.parent
# Expensive compiles (MJX sim gradients, whole-script runs) run only with MAIRL_SLOW_TESTS=1: the CI suite's budget.
SLOW = pytest.mark.skipif(not os.environ.get("MAIRL_SLOW_TESTS"), reason="slow (set MAIRL_SLOW_TESTS=1)")
# MAIRL_TEST_CACHE=<dir>: another (e.g. empty) cache directory, to measure the suite's cold-cache (fresh clone) cost.
CACHE = Path(os.environ.get("MAIRL_TEST_CACHE") or ROOT / ".jax_cache")
# In this process too: many tests build the same tiny program again (a new harness is a new jit), so after the
# first compile the others load it from disk.
jax.config.update("jax_compilation_cache_dir", str(CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
# Test-only jit options: XLA's cheapest CPU optimisation level compiles MJX programs ~30% faster; run speed is
# irrelevant to the tests that use it.
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def default_opt_env() -> dict:
    """cli_env() without the Makefile's fast-compile XLA flags: XLA's default optimisation level, for a subprocess
    that runs many iterations (there compiling more costs less than running slower programs)."""
    env = cli_env()
    flags = [f for f in env.get("XLA_FLAGS", "").split()
             if f.split("=", 1)[0].lstrip("-") not in FAST_COMPILE]
    env["XLA_FLAGS"] = " ".join(flags)
    return env


def cli_env() -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    # Identical programs across test processes compile once.
    env.update(JAX_COMPILATION_CACHE_DIR=str(CACHE), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return env


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "mairl_jax.cli", *args]


@pytest.fixture
def run_cli():
    def _run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
        return subprocess.run(cli_command(*args), cwd=ROOT, env=cli_env(), capture_output=True, text=True,
                              timeout=timeout)
    return _run


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With MAIRL_TEST_TIMES=<file>: appends "<cpu_s> <wall_s> <test id>" per test (setup + call + teardown; CPU
    of this process and its finished subprocesses), to find what makes the suite slow when wall times are skewed
    by other jobs on the machine."""
    path = os.environ.get("MAIRL_TEST_TIMES")
    if not path:
        yield
        return
    import resource
    import time

    def cpu():
        return sum(resource.getrusage(w).ru_utime + resource.getrusage(w).ru_stime
                   for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))

    c0, t0 = cpu(), time.time()
    yield
    with open(path, "a") as f:
        f.write(f"{cpu() - c0:.1f} {time.time() - t0:.1f} {item.nodeid}\n")


# The suite's costliest files, costliest first (CPU s per file on the 2-core CI machine: MAIRL_TEST_TIMES). Run
# first, so that under `-n 2 --dist loadfile` the cheap files fill the end and neither worker finishes long after
# the other. Only the order changes; a file missing here runs after these in its usual place.
HEAVY_FIRST = ("test_reliability.py", "test_continuous_learning.py", "test_sweep.py", "test_baselines.py",
               "test_run.py", "test_reward_load.py", "test_ur5.py", "test_pathwise.py", "test_accelerator.py",
               "test_native_mujoco.py", "test_brax_envs.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: within a file, the usual order
