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
a config that passes may still fail at run time, but one that is refused could never have run.

The env is not built when its sizes cannot matter: the bound is first taken with 1-dimensional observations
and actions (refused already if that does not fit) and with a generous `MAX_DIM` (passes without the env if
that fits); only in between is the env built for its true spec.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Callable, Optional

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
