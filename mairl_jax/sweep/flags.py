"""The sweep's command line: its own flags (--seeds, --grid, --devices, --compile-cache), the grid's points, and
the multi-host start-up (before anything touches a JAX backend). See mairl_jax.sweep for the whole story."""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
from typing import Sequence


SEEDS_MAX = 1024  # seeds of one sweep (one vmapped program): more is a typo or a job for several sweeps


class SweepError(RuntimeError):
    """A sweep cannot start or had to stop; the message is one line for the user."""


# --------------------------------------------------------------------------------------------------------------
# Multi-host start-up (before anything touches a JAX backend)
# --------------------------------------------------------------------------------------------------------------

def cluster_detected(environ=os.environ) -> str | None:
    """The cluster kind if this process is one of several launched together, else None."""
    if all(k in environ for k in ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID",
                                  "SLURM_LOCALID")) and int(environ["SLURM_NTASKS"]) > 1:
        return "slurm"
    if "OMPI_MCA_orte_hnp_uri" in environ and int(environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        return "ompi"
    if environ.get("JAX_COORDINATOR_ADDRESS") and int(environ.get("JAX_NUM_PROCESSES", "1")) > 1:
        return "env"
    return None


def maybe_initialize_distributed(environ=os.environ) -> bool:
    """jax.distributed.initialize() when a cluster is detected (see the module docstring). Returns whether it ran."""
    kind = cluster_detected(environ)
    if kind is None:
        return False
    import jax

    if kind == "env":  # jax reads the coordinator from the environment itself, but not the process count/id
        if "JAX_PROCESS_ID" not in environ:
            raise SweepError("JAX_COORDINATOR_ADDRESS and JAX_NUM_PROCESSES are set but JAX_PROCESS_ID is not")
        jax.distributed.initialize(num_processes=int(environ["JAX_NUM_PROCESSES"]),
                                   process_id=int(environ["JAX_PROCESS_ID"]))
    else:  # SLURM and Open MPI are auto-detected by jax
        jax.distributed.initialize()
    return True


# --------------------------------------------------------------------------------------------------------------
# Arguments and the grid
# --------------------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class SweepArgs:
    seeds: int
    grid: tuple[str, ...]
    run_dir: str | None
    devices: int | None
    compile_cache: str | None  # None: compile_cache.default_dir() unless JAX has one; "off": none
    cli_argv: tuple[str, ...]  # everything else, for cli.parse


@dataclasses.dataclass(frozen=True)
class GridPoint:
    """One point of the grid: (dotted key, value as typed) pairs; `name` is its directory."""

    overrides: tuple[tuple[str, str], ...] = ()

    @property
    def name(self) -> str:
        return "__".join(f"{k}={v}" for k, v in self.overrides) or "base"

    def argv(self) -> list[str]:
        return [a for k, v in self.overrides for a in (f"--{k}", v)]


def parse_args(argv: Sequence[str], doc: str | None = None) -> SweepArgs:
    """Splits the sweep's own flags from the CLI's. doc: what -h / --help prints (mairl_jax.sweep passes its
    module docstring; default this module's)."""
    p = argparse.ArgumentParser(prog="python -m mairl_jax.sweep", add_help=False)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--grid", action="append", default=[])
    p.add_argument("--run-dir", "--run_dir", dest="run_dir", default=None)
    p.add_argument("--devices", type=int, default=None)
    p.add_argument("--compile-cache", "--compile_cache", dest="compile_cache", default=None)
    p.add_argument("--seed", dest="single_seed", default=None)
    known, rest = p.parse_known_args(list(argv))
    if "-h" in rest or "--help" in rest:
        print((doc or __doc__) + "\nConfig flags: python -m mairl_jax.cli --help")
        raise SystemExit(0)
    if known.single_seed is not None:
        raise SweepError("--seed is a single-run flag; a sweep takes --seeds N (seeds 0..N-1)")
    if known.seeds is None or known.seeds < 1:
        raise SweepError("--seeds N (N >= 1) is required")
    if known.seeds > SEEDS_MAX:
        raise SweepError(f"--seeds {known.seeds}: at most {SEEDS_MAX} seeds in one sweep (run several sweeps)")
    if known.devices is not None and known.devices < 1:
        raise SweepError(f"--devices must be >= 1, got {known.devices}")
    return SweepArgs(known.seeds, tuple(known.grid), known.run_dir, known.devices, known.compile_cache, tuple(rest))


def _check_key(key: str) -> None:
    """Raises SweepError unless `key` is a dotted path to a (leaf) field of Config."""
    from mairl_jax.config import Config

    if key in ("seed", "run_dir", "env", "algo", "preset", "force_new"):
        raise SweepError(f"--grid: '{key}' cannot be swept (seeds come from --seeds; run one sweep per {key})")
    node = Config()
    for part in key.split("."):
        if not dataclasses.is_dataclass(node) or part not in {f.name for f in dataclasses.fields(node)}:
            raise SweepError(f"--grid: unknown config key '{key}'")
        node = getattr(node, part)
    if dataclasses.is_dataclass(node):
        raise SweepError(f"--grid: '{key}' is a section; name one of its fields ('{key}.<field>')")


def grid_points(specs: Sequence[str]) -> list[GridPoint]:
    """The Cartesian product of `key=v1,v2` specs, in the order given."""
    axes, seen = [], set()
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip().lstrip("-")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key or not vals:
            raise SweepError(f"--grid expects key=v1,v2 (e.g. train.entropy_weight=0.1,1.0), got '{spec}'")
        if key in seen:
            raise SweepError(f"--grid: key '{key}' given twice")
        _check_key(key)
        seen.add(key)
        axes.append([(key, v) for v in dict.fromkeys(vals)])
    return [GridPoint(tuple(combo)) for combo in itertools.product(*axes)]
