"""What a MAIRL configuration is, said from the config itself: its label in every table and its deviations from
the paper's configuration (`--preset paper`).

    label(cfg)        "MAIRL(s,a)" for the paper's method; additions to the policy loss are named in it, e.g.
                      "MAIRL(s,a) + D-weighted BC (w=1)", "MAIRL(s,a) + D-weighted BC (w=1), D frozen (control)"
    deviations(cfg)   {dotted field: (value, the paper's value)} for every algorithmic setting that differs from
                      the paper's preset of the same env (sizes and run settings are not deviations)

docs/DESIGN.md's table of deviations lists every field that `ours` changes (tests/test_variants.py checks it).
"""
from __future__ import annotations

import dataclasses

from mairl_jax.config import Config, flatten, preset_config, to_dict

# Sizes, budgets and run settings: how much and where, not what the method is.
SIZE_FIELDS = frozenset({
    "seed", "preset", "run_dir", "demos", "backend", "force_new", "demo_episodes", "demo_steps", "demo_seed",
    "reward_map", "train.num_envs", "train.horizon", "train.iterations", "train.buffer_size", "train.float64",
    "train.max_nonfinite", "train.max_minutes", "train.iters_per_chunk", "train.checkpoint_every",
    "train.eval_episodes", "train.eval_every", "train.keep_checkpoints",
    "disc.batch", "dynamics.batch", "policy.bc_batch",
})


def deviations(cfg: Config) -> dict[str, tuple]:
    """{field: (cfg's value, the paper's value)} of the algorithmic settings where cfg is not the paper's."""
    paper = flatten(to_dict(preset_config(cfg.env, "paper", algo=cfg.algo, reward_input=cfg.reward_input)))
    mine = flatten(to_dict(cfg))
    return {k: (v, paper[k]) for k, v in mine.items() if k not in SIZE_FIELDS and paper.get(k) != v}


def _num(x: float) -> str:
    return f"{x:g}"


def label(cfg: Config) -> str:
    """The name of what cfg runs: the algorithm and reward input, then every addition to the policy's loss or
    to what the reward is trained against (the changes that make it another method); the rest of the
    deviations (alpha, update counts, normaliser, ...) are settings, listed by `deviations`."""
    algo = {"mairl": "MAIRL", "mgail": "MGAIL"}.get(cfg.algo, cfg.algo.upper())
    name = f"{algo}({cfg.reward_input})" if cfg.algo in ("mairl", "airl") else algo
    parts = []
    if cfg.policy.expert_term_weight > 0:
        parts.append(f"D-weighted BC (w={_num(cfg.policy.expert_term_weight)})")
    if cfg.policy.bc_weight > 0:
        parts.append(f"BC (lambda={_num(cfg.policy.bc_weight)})")
    if cfg.critic.kind != "none":
        parts.append("critic")
    out = name + "".join(f" + {p}" for p in parts)
    if cfg.disc.lr == 0:
        out += ", D frozen at init (control)"
    return out


def describe(cfg: Config) -> str:
    """label(cfg) and, in brackets, the other deviations as `field=value` (empty brackets dropped)."""
    named = {"policy.expert_term_weight", "policy.bc_weight", "critic.kind", "disc.lr"}
    rest = [f"{k}={v!r}" for k, (v, _) in sorted(deviations(cfg).items()) if k not in named]
    return label(cfg) + (f" [{', '.join(rest)}]" if rest else "")


def with_paper_generator(cfg: Config) -> Config:
    """cfg without the additions `label` names (the paper's generator at cfg's other settings)."""
    return dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, expert_term_weight=0.0, bc_weight=0.0),
                               critic=dataclasses.replace(cfg.critic, kind="none"))
