"""The algorithm registry: one `AlgoInfo` per `--algo` name, read by the CLI, validation, dispatch and reuse.

Adding an algorithm is one module plus one registration:

    # mairl_jax/baselines/my_algo.py: run(cfg) -> summary; optional harness(cfg, env, [demos,] expert), PRESETS
    AlgoInfo("my_algo", "mairl_jax.baselines.my_algo", reward="gail"),  # a line of BUILTIN below
    # (or, from a plugin or a test: algos.register(AlgoInfo(...)))

Nothing else keys on the name: `Config.algo` is a plain `str` checked against `names()` (validate.FIELDS, and
`cli.parse` before it builds the algorithm's defaults); `dispatch` imports `module` by its dotted path;
`reuse.reward` picks the scorer named by `reward`; `reuse.saved_run` refuses runs without `has_networks`.
Layer 4 (tests/test_imports.py): nothing below it (config, run, core, ...) may import this module. A few of
those layers still name MAIRL / MGAIL themselves (config.preset_config's expert term, run/memory.py's pathwise
sizes, variants.name); a new algorithm gets their non-MAIRL default.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional

# Features an algorithm may support (AlgoInfo.supports); validate refuses the flags of a feature it lacks.
PATHWISE = "pathwise"  # reads train.gradient (model / imagined / sim), policy.bc_weight and critic.kind
EXPERT_TERM = "expert_term"  # AIRL's D with log pi in its logit: policy.expert_term_weight
SWEEP = "sweep"  # its Harness has a vmappable program (mairl_jax.sweep trains many seeds in one program)


@dataclasses.dataclass(frozen=True)
class AlgoInfo:
    """One registered algorithm."""

    name: str
    """The `--algo` value (also in run dir names and summary.json)."""
    module: str
    """Dotted module exposing run(cfg) -> summary; optionally harness(cfg, env, [demos,] expert) -> loop.Harness
    (training loop, sweeps, loading the run) and PRESETS (dispatch.with_preset)."""
    reward: Optional[str] = None
    """Scorer of its learned reward in reuse.reward ('airl', 'gail', 'gan_gcl'); None: no reward to load."""
    has_networks: bool = True
    """Its run dir holds checkpointed networks (reuse.saved_run can open it); False for the tabular methods."""
    supports: frozenset = frozenset()
    """Features among PATHWISE, EXPERT_TERM, SWEEP."""


def register(info: AlgoInfo) -> AlgoInfo:
    """Adds info under info.name (ValueError if the name is taken: a second registration would shadow the first)."""
    if info.name in REGISTRY:
        raise ValueError(f"algorithm {info.name!r} is already registered ({REGISTRY[info.name].module})")
    REGISTRY[info.name] = info
    return info


def names(where: Callable[[AlgoInfo], bool] = lambda info: True) -> list[str]:
    """The registered names (in registration order) of the algorithms for which where(info) holds."""
    return [name for name, info in REGISTRY.items() if where(info)]


def supporting(feature: str) -> list[str]:
    """The names of the algorithms that support `feature` (PATHWISE, EXPERT_TERM, SWEEP)."""
    return names(lambda info: feature in info.supports)


def get(name: str) -> AlgoInfo:
    """The AlgoInfo of `name`; ValueError in the one-line form of the other bad flags for an unknown one."""
    if name not in REGISTRY:
        raise ValueError(f"--algo {name}: must be one of {', '.join(names())}")
    return REGISTRY[name]


def supports(name: str, feature: str) -> bool:
    """True if registered algorithm `name` supports `feature` (False for an unknown name)."""
    return name in REGISTRY and feature in REGISTRY[name].supports


_BASELINES = "mairl_jax.baselines."
BUILTIN = (
    AlgoInfo("mairl", "mairl_jax.run.runner", reward="airl", supports=frozenset({PATHWISE, EXPERT_TERM, SWEEP})),
    AlgoInfo("mgail", _BASELINES + "mgail", reward="gail", supports=frozenset({PATHWISE, SWEEP})),
    AlgoInfo("bc", _BASELINES + "bc"),
    AlgoInfo("gail", _BASELINES + "adversarial_ppo", reward="gail", supports=frozenset({SWEEP})),
    AlgoInfo("airl", _BASELINES + "adversarial_ppo", reward="airl", supports=frozenset({SWEEP})),
    AlgoInfo("gan_gcl", _BASELINES + "gan_gcl", reward="gan_gcl", supports=frozenset({SWEEP})),
    AlgoInfo("maxent_irl", _BASELINES + "tabular_runner", has_networks=False),
    AlgoInfo("lp_irl", _BASELINES + "tabular_runner", has_networks=False),
)
REGISTRY: dict[str, AlgoInfo] = {info.name: info for info in BUILTIN}  # register() adds to it
assert len(REGISTRY) == len(BUILTIN), "two built-in algorithms share a name"
