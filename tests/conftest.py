"""Shared helpers: run the CLI in a subprocess (as a user would), with a shared compilation cache."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / ".jax_cache"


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
