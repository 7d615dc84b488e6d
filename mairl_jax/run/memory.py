"""Will a config fit? A lower bound of the memory a run holds at once, checked before anything is compiled.

`check(cfg)` (called by cli.prepare, after validate.check_config) adds up what must exist together on the
device, from the config and the env's spec alone (float32, 4 bytes a number):

    buffer       train.buffer_size transitions (s, a, s', term, done)
    env states   train.num_envs states (at least their observations)
    rollout      one iteration's transitions [T, N] (train.horizon x train.num_envs)
    activations  the policy's hidden layers on the whole rollout [T, N] (MAIRL / MGAIL: the pathwise gradient
                 goes back through every step of it)
    D / F batch  disc.batch expert + policy transitions, dynamics.batch transitions (attention: a d_model
                 token per state and action dimension)
    evaluation   train.eval_episodes envs twice (sampled and mean action), each with its state and one step
    demos        GridWorld's generated demonstrations (demo_episodes x demo_steps transitions)

and refuses a config whose bound exceeds the memory of the device (`memory_stats()['bytes_limit']` where the
backend reports it, else the host's RAM) with ONE line naming the flag of the largest part and the bytes. The
bound is deliberately low (XLA's temporaries, the networks' gradients and the optimiser state come on top), so
a config that passes may still be refused by `check_compiled` below (or fail at run time), but one that is
refused could never have run.

The env is not built when its sizes cannot matter: the bound is first taken with 1-dimensional observations
and actions (refused already if that does not fit) and with a generous `MAX_DIM` (passes without the env if
that fits); only in between is the env built for its true spec.

`check_compiled(compiled)` is the second check, once the training chunk is compiled (ahead of time, before it
first runs: loop.Harness.compiled_chunk, sweep.program.SeedSweep.compiled_step): XLA's own account of the
program (`compiled.memory_analysis()`: arguments + outputs - donated + temporaries), so XLA's temporaries,
the gradients and the optimiser state are counted too. Refused in one line (DoesNotFit, a ValueError: exit 2,
and the CLI puts the run dir back as it was); skipped where the backend gives no analysis.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, Optional

from mairl_jax.config import Config

FLOAT = 4
MAX_DIM = 512  # more observation / action dimensions than any registered env has


@dataclasses.dataclass(frozen=True)
class Dims:
    obs: int
    act: int


@dataclasses.dataclass(frozen=True)
class Part:
    name: str
    flag: str  # the flag that sizes it (named in the refusal)
    value: object
    bytes: int


def parts(cfg: Config, d: Dims, seeds: int = 1) -> list[Part]:
    """The memory a run of cfg holds at once, part by part (lower bounds, see the module docstring); `seeds`: a
    sweep's vmapped seeds (every part but the shared demonstrations is per seed)."""
    t, n, T = cfg.train, cfg.train.num_envs, cfg.train.horizon
    trans = 2 * d.obs + d.act + 2  # s, a, s', term, done
    rows = max(t.buffer_size // n, 1)
    pathwise = cfg.algo in ("mairl", "mgail")
    width = cfg.policy.hidden * max(cfg.policy.depth, 1)
    tokens = (d.obs + d.act) * cfg.dynamics.d_model if cfg.dynamics.kind == "attention" else cfg.dynamics.hidden
    out = [
        Part("replay buffer", "--train.buffer-size", t.buffer_size, rows * n * trans * FLOAT),
        Part("env states", "--train.num-envs", n, n * d.obs * FLOAT),
        Part(f"rollout [T={T}, N={n}]", "--train.num-envs", n, T * n * trans * FLOAT),
        Part(f"policy activations on the rollout [T={T}, N={n}]", "--train.num-envs", n,
             T * n * width * FLOAT if pathwise else 0),
        Part("discriminator batch", "--disc.batch", cfg.disc.batch, 2 * cfg.disc.batch * trans * FLOAT),
        Part("dynamics batch", "--dynamics.batch", cfg.dynamics.batch,
             cfg.dynamics.batch * (trans + tokens) * FLOAT if pathwise else 0),
        Part("evaluation envs", "--train.eval-episodes", t.eval_episodes, 2 * t.eval_episodes * trans * FLOAT),
    ]
    out = [dataclasses.replace(p, bytes=p.bytes * seeds) for p in out]
    if cfg.demos is None and cfg.env == "gridworld":
        out.append(Part("generated demonstrations", "--demo-episodes", cfg.demo_episodes,
                        cfg.demo_episodes * cfg.demo_steps * trans * FLOAT))
    return out


def device_bytes() -> tuple[int, str]:
    """(bytes, what) of the memory a run has: the first device's bytes_limit, else the host's RAM."""
    import jax

    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # a backend without memory statistics
        stats = {}
    if stats.get("bytes_limit"):
        return int(stats["bytes_limit"]), f"{jax.devices()[0].device_kind} memory"
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "host RAM"


def show(n: float) -> str:
    """Bytes for a person: 1.2 GB, 340 MB, ..."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} B"


def refusal(cfg: Config, d: Dims, available: int, what: str, seeds: int = 1) -> Optional[str]:
    """The one-line refusal if the bound of cfg exceeds `available` bytes, else None."""
    ps = parts(cfg, d, seeds)
    total = sum(p.bytes for p in ps)
    if total <= available:
        return None
    big = max(ps, key=lambda p: p.bytes)
    per = f" for {seeds} seeds" if seeds > 1 else ""
    return (f"{big.flag} {big.value}: the run needs at least {show(total)}{per} ({big.name}: {show(big.bytes)}) but "
            f"the device has {show(available)} ({what}); lower it")


def spec_dims(cfg: Config) -> Dims:
    """The env's observation / action sizes (builds the env)."""
    from mairl_jax.run.inputs import make_env

    spec = make_env(cfg).spec
    return Dims(spec.obs_dim, spec.act_dim)


def sweep_seeds_per_device(seeds: int, devices: Optional[int] = None) -> int:
    """How many of a sweep's seeds one device holds (the seed axis is sharded over the devices; padded)."""
    import jax

    return -(-seeds // (devices or jax.device_count()))


def check(cfg: Config, available: Optional[tuple[int, str]] = None,
          dims: Callable[[Config], Dims] = spec_dims, seeds: int = 1) -> None:
    """Raises ValueError (one line: the flag, the bytes needed and available) if cfg cannot fit; see the module
    docstring. Nothing is compiled; the env is built only when its sizes decide. `seeds`: a sweep's seeds on one
    device (sweep_seeds_per_device)."""
    available, what = available or device_bytes()
    low = refusal(cfg, Dims(1, 1), available, what, seeds)
    if low is not None:
        raise ValueError(low)
    if refusal(cfg, Dims(MAX_DIM, MAX_DIM), available, what, seeds) is None:
        return
    message = refusal(cfg, dims(cfg), available, what, seeds)
    if message is not None:
        raise ValueError(message)


class DoesNotFit(ValueError):
    """A compiled program needs more memory than the device has (one line: bytes needed and available)."""


# What sizes the training chunk's arguments and temporaries (named in check_compiled's refusal): the compiled
# program does not say which flag made it big.
CHUNK_FLAGS = "--train.num-envs, --train.horizon, --train.buffer-size or --train.iters-per-chunk"


def compiled_bytes(compiled: Any) -> Optional[dict[str, int]]:
    """{arguments, outputs, temporaries, aliased, total} bytes [B] one device holds while `compiled` (a
    jax.stages.Compiled) runs, from compiled.memory_analysis(); None where the backend reports none.

    total = arguments + outputs - aliased + temporaries: an output that aliases a donated argument
    (donate_argnums, the sweep's state) reuses that argument's buffer, so it is counted once."""
    try:
        stats = compiled.memory_analysis()
    except Exception:  # a backend without the analysis (NotImplementedError, XlaRuntimeError, ...)
        return None
    if isinstance(stats, (list, tuple)):  # one entry per device program: the largest decides
        sizes = [s for s in (_sizes(x) for x in stats) if s is not None]
        return max(sizes, key=lambda d: d["total"]) if sizes else None
    return _sizes(stats)


def _sizes(stats: Any) -> Optional[dict[str, int]]:
    """compiled_bytes of one CompiledMemoryStats (None: no stats, or not the fields it should have)."""
    if stats is None:
        return None
    try:
        out = {name: int(getattr(stats, f"{field}_size_in_bytes")) for name, field in
               (("arguments", "argument"), ("outputs", "output"), ("temporaries", "temp"), ("aliased", "alias"))}
    except (AttributeError, TypeError, ValueError):
        return None
    out["total"] = out["arguments"] + out["outputs"] - out["aliased"] + out["temporaries"]
    return out


def compiled_refusal(sizes: Optional[dict[str, int]], available: int, what: str) -> Optional[str]:
    """The one-line refusal if sizes["total"] (compiled_bytes) exceeds `available` bytes, else None (also for
    sizes None: nothing to check)."""
    if sizes is None or sizes["total"] <= available:
        return None
    return (f"the training chunk needs {show(sizes['total'])} once compiled (arguments {show(sizes['arguments'])}, outputs "
            f"{show(sizes['outputs'])}, XLA temporaries {show(sizes['temporaries'])}) but the device has "
            f"{show(available)} ({what}); lower {CHUNK_FLAGS}")


def check_compiled(compiled: Any, available: Optional[tuple[int, str]] = None) -> None:
    """Raises DoesNotFit (one line) if the compiled program cannot fit the device (device_bytes, or `available`
    = (bytes, what)); nothing to check where the backend gives no memory analysis. Call it after compile and
    before the first call: nothing has run yet."""
    sizes = compiled_bytes(compiled)
    if sizes is None:
        return
    message = compiled_refusal(sizes, *(available or device_bytes()))
    if message is not None:
        raise DoesNotFit(message)
