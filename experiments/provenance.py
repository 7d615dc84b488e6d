"""Where a result came from: the commit and the device, written next to every number the experiments produce."""
from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def git_commit(short: bool = False) -> str:
    """$MAIRL_COMMIT when set (the GPU machine's copy of the tree may carry a stale .git), else HEAD."""
    if os.environ.get("MAIRL_COMMIT"):
        sha = os.environ["MAIRL_COMMIT"]
        return sha[:10] if short else sha
    try:
        args = ["git", "rev-parse", *(["--short"] if short else []), "HEAD"]
        out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        out = ""
    return out or "unknown"


def device() -> str:
    """The first JAX device, the CPU and its core count, e.g. 'gpu: NVIDIA H100 80GB HBM3 (x86_64, 16 cores)'."""
    import jax

    d = jax.devices()[0]
    return f"{d.platform}: {d.device_kind} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
