"""Input validation before anything is written: `check_config`, `check_inputs`, `check_run_dir`.

`check_config(cfg)` refuses every value outside its field's range with ONE line naming the flag, the value
and what is allowed, e.g. "--train.num-envs -4: must be an integer >= 1". The ranges are a table, `FIELDS`
(dotted field path -> (predicate, allowed-range text)): a new numeric field of config.py is one line there,
and tests/test_bad_input.py fails for a numeric field without an entry. `Literal` fields are checked against
their choices without an entry (tyro checks them too, except for a default taken from `--preset`).
Rules that tie several fields together are `CROSS_RULES` (functions cfg -> message or None); among them the
combinations that would silently do nothing (`--backend` on an env without physics, `--train.gradient` for an
algorithm that is not pathwise, a preset GridWorld does not have, `--demo-steps` where the env keeps its own
episode length, a `--reward-map` that is no .npy file). Sizes that cannot fit the device: mairl_jax/run/memory.py.

`check_inputs(cfg)` reads the input files a config names (--reward-map, --demos) the way the run will, so
that a bad file is refused before the run directory is touched. `check_run_dir(path)` raises an OSError
(with .filename) when the run directory cannot be created or written; the CLI maps it to its own exit code.
"""
from __future__ import annotations

import dataclasses
import errno
import math
import os
import typing
from pathlib import Path
from typing import Any, Callable, Optional

from mairl_jax import algos
from mairl_jax.config import Config

Predicate = Callable[[Any], bool]


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def int_at_least(lo: int) -> tuple[Predicate, str]:
    return (lambda v: _integer(v) and v >= lo), f"an integer >= {lo}"


def int_between(lo: int, hi: int) -> tuple[Predicate, str]:
    return (lambda v: _integer(v) and lo <= v <= hi), f"an integer in [{lo}, {hi}]"


def positive() -> tuple[Predicate, str]:
    return (lambda v: _number(v) and v > 0), "a finite number > 0"


def non_negative(note: str = "") -> tuple[Predicate, str]:
    return (lambda v: _number(v) and v >= 0), "a finite number >= 0" + note


def finite() -> tuple[Predicate, str]:
    return _number, "a finite number"


def unit_interval() -> tuple[Predicate, str]:
    return (lambda v: _number(v) and 0 < v <= 1), "a number in (0, 1]"


def closed_unit_interval() -> tuple[Predicate, str]:
    return (lambda v: _number(v) and 0 <= v <= 1), "a number in [0, 1]"


def one_of(choices: Callable[[], list[str]] | tuple[str, ...]) -> tuple[Predicate, str]:
    """A string among `choices` (a tuple, or a function giving them: evaluated only when the check runs)."""
    get = choices if callable(choices) else (lambda: list(choices))

    class _OneOf:  # the allowed text is computed lazily too (the env list imports the env modules)
        def __str__(self):
            return "one of " + ", ".join(get())

    return (lambda v: v in get()), _OneOf()


def _env_names() -> list[str]:
    from envs import registry

    return registry.names()


SEED_MAX = 2**32 - 1  # jax.random.PRNGKey keeps 32 bits: 2**32 would silently be seed 0 again

# Every numeric field (and the free-form strings with a known set of values). One line per field.
FIELDS: dict[str, tuple[Predicate, Any]] = {
    "env": one_of(_env_names),
    "algo": one_of(algos.names),  # the registry's names at check time (an algorithm registered later counts)
    "seed": int_between(0, SEED_MAX),
    "demo_episodes": int_at_least(1),
    "demo_steps": int_at_least(1),
    "demo_seed": int_between(0, SEED_MAX),
    "backend": one_of(("auto", "mjx", "generalized", "positional", "spring", "native")),
    "policy.hidden": int_at_least(1),
    "policy.updates_per_iter": int_at_least(1),
    "policy.depth": int_at_least(0),
    "policy.bc_weight": non_negative(" (0 = off)"),
    "policy.expert_term_weight": non_negative(" (0 = off)"),
    "policy.lr": positive(),
    "policy.init_log_std": finite(),
    "policy.min_log_std": finite(),
    "policy.max_log_std": finite(),
    "policy.gumbel_tau": positive(),
    "policy.bc_batch": int_at_least(1),
    "policy.imagined_updates": int_at_least(0),
    "policy.imagined_batch": int_at_least(1),
    "disc.hidden": int_at_least(1),
    "disc.depth": int_at_least(0),
    "disc.lr": non_negative(" (0 = D frozen at its random init: the control of the expert-side terms)"),
    "disc.updates_per_iter": int_at_least(1),
    "disc.batch": int_at_least(1),
    "disc.ema": unit_interval(),
    "disc.recent_iters": int_at_least(0),
    "disc.max_accuracy": unit_interval(),
    "dynamics.d_model": int_at_least(1),
    "dynamics.heads": int_at_least(1),
    "dynamics.hidden": int_at_least(1),
    "dynamics.lr": positive(),
    "dynamics.updates_per_iter": int_at_least(1),
    "dynamics.batch": int_at_least(1),
    "dynamics.seq_len": int_at_least(1),
    "critic.hidden": int_at_least(1),
    "critic.depth": int_at_least(0),
    "critic.lr": positive(),
    "critic.lam": closed_unit_interval(),
    "critic.updates_per_iter": int_at_least(1),
    "train.num_envs": int_at_least(1),
    "train.horizon": int_at_least(1),
    "train.iterations": int_at_least(1),
    "train.warmup_iters": int_at_least(0),
    "train.gamma": unit_interval(),
    "train.entropy_weight": non_negative(),
    "train.truncation": int_at_least(0),
    "train.imagined_horizon": int_at_least(1),
    "train.grad_clip": positive(),
    "train.buffer_size": int_at_least(1),
    "train.max_nonfinite": int_at_least(1),
    "train.max_minutes": non_negative(" (0 = no budget)"),
    "train.iters_per_chunk": int_at_least(1),
    "train.checkpoint_every": int_at_least(1),
    "train.eval_episodes": int_at_least(1),
    "train.eval_every": int_at_least(1),
    "train.keep_checkpoints": int_at_least(1),
}


def flag(path: str) -> str:
    """The command-line flag of a dotted field path (tyro spells underscores as hyphens)."""
    return "--" + path.replace("_", "-")


def env_takes(env: str, option: str) -> bool:
    """True if registered env `env` takes run option `option` (e.g. 'reward_map'; registry.EnvInfo.options)."""
    from envs import registry

    try:
        return option in registry.info(env).options
    except ValueError:  # an unknown env (reported by the `env` field's own check)
        return False


def _reward_map_rule(cfg: Config) -> Optional[str]:
    if cfg.reward_map is None or env_takes(cfg.env, "reward_map"):
        return None
    takers = [n for n in _env_names() if env_takes(n, "reward_map")]
    return f"--reward-map {cfg.reward_map}: this env ({cfg.env}) has no reward map (envs that take one: {', '.join(takers)})"


def _schedule_rule(cfg: Config) -> Optional[str]:
    t = cfg.train
    if t.iterations % t.iters_per_chunk:
        return (f"--train.iterations {t.iterations}: must be a positive multiple of --train.iters-per-chunk "
                f"({t.iters_per_chunk})")
    return None


def _buffer_rule(cfg: Config) -> Optional[str]:
    t = cfg.train
    if t.buffer_size < t.num_envs:
        return f"--train.buffer-size {t.buffer_size}: must be >= --train.num-envs ({t.num_envs})"
    return None


def _policy_shares_rule(cfg: Config) -> Optional[str]:
    u, n = cfg.policy.updates_per_iter, cfg.train.num_envs
    if n % u:
        return f"--policy.updates-per-iter {u}: must divide --train.num-envs ({n}); each update takes N / U envs"
    return None


def _log_std_rule(cfg: Config) -> Optional[str]:
    p = cfg.policy
    if p.min_log_std > p.max_log_std:
        return f"--policy.min-log-std {p.min_log_std}: must be <= --policy.max-log-std ({p.max_log_std})"
    return None


def _heads_rule(cfg: Config) -> Optional[str]:
    d = cfg.dynamics
    if d.kind == "attention" and d.d_model % d.heads:
        return f"--dynamics.heads {d.heads}: must divide --dynamics.d-model ({d.d_model})"
    return None


def _pathwise(algo: str) -> bool:
    """The algorithm reads train.gradient, policy.bc_weight and critic.kind (the registry's PATHWISE)."""
    return algos.supports(algo, algos.PATHWISE)


def _pathwise_names() -> str:
    return " / ".join(algos.supporting(algos.PATHWISE))


def _bc_weight_rule(cfg: Config) -> Optional[str]:
    if cfg.policy.bc_weight > 0 and (not _pathwise(cfg.algo) or cfg.train.gradient == "sim"):
        return (f"--policy.bc-weight {cfg.policy.bc_weight}: only for --algo {_pathwise_names()} with "
                f"--train.gradient model or imagined (got {cfg.algo}, {cfg.train.gradient})")
    return None


def _expert_term_rule(cfg: Config) -> Optional[str]:
    if cfg.policy.expert_term_weight > 0 and not algos.supports(cfg.algo, algos.EXPERT_TERM):
        return (f"--policy.expert-term-weight {cfg.policy.expert_term_weight}: only for --algo "
                f"{' / '.join(algos.supporting(algos.EXPERT_TERM))} (AIRL's D with log pi in its logit; got {cfg.algo})")
    return None


def _critic_rule(cfg: Config) -> Optional[str]:
    if cfg.critic.kind != "none" and (not _pathwise(cfg.algo) or cfg.train.gradient == "sim"):
        return (f"--critic.kind {cfg.critic.kind}: only for --algo {_pathwise_names()} with --train.gradient model "
                f"or imagined (got {cfg.algo}, {cfg.train.gradient})")
    if cfg.critic.kind != "none" and cfg.train.gamma >= 1.0:
        return f"--critic.kind {cfg.critic.kind}: needs --train.gamma below 1 (got {cfg.train.gamma})"
    return None


# --- combinations that would do nothing: refused rather than silently ignored ------------------------------------
PURE_JAX_ENVS = ("pointmass",)  # continuous envs whose factory takes `backend` but has no physics engine
GRIDWORLD_PRESETS = ("paper", "tiny")  # the presets the GridWorld family defines (others would run `paper`)
GRIDWORLD_MAX_STEPS = 1000  # a 5x5 grid's soft-optimal expert mixes within ~25 steps


def _run_dir_rule(cfg: Config) -> Optional[str]:
    if cfg.run_dir is not None and not str(cfg.run_dir).strip():
        return f"--run-dir {cfg.run_dir!r}: must name a directory (an empty path would write into the current one)"
    return None


def _backend_rule(cfg: Config) -> Optional[str]:
    if cfg.backend == "auto" or (env_takes(cfg.env, "backend") and cfg.env not in PURE_JAX_ENVS):
        return None
    return (f"--backend {cfg.backend}: this env ({cfg.env}) has no physics backend to choose (the flag is for the "
            "brax / MuJoCo envs)")


def _gradient_rule(cfg: Config) -> Optional[str]:
    if cfg.train.gradient == "model" or _pathwise(cfg.algo):
        return None
    return (f"--train.gradient {cfg.train.gradient}: only --algo {_pathwise_names()} take a pathwise "
            f"gradient; {cfg.algo} ignores it")


def _preset_rule(cfg: Config) -> Optional[str]:
    from mairl_jax.config import env_family

    if env_family(cfg.env) == "gridworld" and cfg.preset not in GRIDWORLD_PRESETS:
        return (f"--preset {cfg.preset}: {cfg.env} has only the {' and '.join(GRIDWORLD_PRESETS)} presets "
                f"(it would run {GRIDWORLD_PRESETS[0]} and record {cfg.preset})")
    return None


def _demo_steps_rule(cfg: Config) -> Optional[str]:
    if env_takes(cfg.env, "episode_length"):  # the steps of a generated episode are the env's episode length
        if cfg.demo_steps > GRIDWORLD_MAX_STEPS:
            return (f"--demo-steps {cfg.demo_steps}: must be <= {GRIDWORLD_MAX_STEPS} (the episode length of "
                    f"{cfg.env}; its expert mixes within ~25 steps)")
        return None
    from mairl_jax.config import preset_config

    try:
        default = preset_config(cfg.env, cfg.preset).demo_steps
    except Exception:  # an unknown env or preset: reported by their own checks
        return None
    if cfg.demo_steps != default:
        return (f"--demo-steps {cfg.demo_steps}: {cfg.env} keeps its own episode length (the flag sets GridWorld's); "
                "leave it unset")
    return None


def _reward_map_file_rule(cfg: Config) -> Optional[str]:
    if cfg.reward_map is not None and not str(cfg.reward_map).endswith(".npy"):
        return f"--reward-map {cfg.reward_map}: must be a .npy file (a 5x5 array written by numpy.save)"
    return None


CROSS_RULES: list[Callable[[Config], Optional[str]]] = [
    _run_dir_rule, _schedule_rule, _buffer_rule, _policy_shares_rule, _log_std_rule, _heads_rule, _reward_map_rule,
    _reward_map_file_rule, _bc_weight_rule, _expert_term_rule, _critic_rule, _backend_rule, _gradient_rule,
    _preset_rule, _demo_steps_rule,
]


def leaf_fields(cls=Config, prefix: str = "") -> list[tuple[str, Any]]:
    """[(dotted path, type)] of every non-section field of a config dataclass, in declaration order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            out.extend(leaf_fields(t, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", t))
    return out


def get(cfg: Config, path: str) -> Any:
    """The value at a dotted path."""
    node = cfg
    for part in path.split("."):
        node = getattr(node, part)
    return node


def _literal_choices(t) -> Optional[tuple]:
    if typing.get_origin(t) is typing.Literal:
        return typing.get_args(t)
    return None


def _show(v: Any) -> str:
    return v if isinstance(v, str) else repr(v)


def check_config(cfg: Config) -> None:
    """Raises ValueError (one line: flag, value, allowed range) for the first field out of range."""
    for path, t in leaf_fields():
        value = get(cfg, path)
        choices = _literal_choices(t)
        if path in FIELDS:
            ok, allowed = FIELDS[path]
        elif choices is not None:
            ok, allowed = (lambda v, c=choices: v in c), "one of " + ", ".join(map(str, choices))
        else:
            continue
        if not ok(value):
            raise ValueError(f"{flag(path)} {_show(value)}: must be {allowed}")
    for rule in CROSS_RULES:
        message = rule(cfg)
        if message:
            raise ValueError(message)


def check_inputs(cfg: Config) -> None:
    """Reads the input files a config names (--reward-map, --demos) as the run will; one-line ValueError.

    Builds the env only when there is a file to check (a MuJoCo env takes a few seconds to build).
    """
    if cfg.reward_map is None and cfg.demos is None:
        return
    from mairl_jax import data
    from mairl_jax.run.inputs import make_env

    try:
        env = make_env(cfg)  # reads and checks the reward map
    except ValueError:
        raise
    except Exception as err:  # e.g. EOFError from np.load of an empty .npy, which load_reward_map lets through
        what = f"--reward-map {cfg.reward_map}" if cfg.reward_map is not None else f"--env {cfg.env}"
        raise ValueError(" ".join(f"{what}: cannot be read ({type(err).__name__}: {err})".split())) from None
    if cfg.demos is not None:
        spec = env.spec
        data.load(cfg.demos, obs_dim=spec.obs_dim, act_dim=spec.act_dim, env=cfg.env, discrete=spec.discrete)


def check_run_dir(path: str | os.PathLike) -> None:
    """Raises an OSError naming the path if `path` cannot be a writable run directory (nothing is created).

    The path must be a directory or not exist yet; its nearest existing ancestor must be a writable directory.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "it is a file, not a directory (--run-dir)", str(p))
    probe = p
    while not probe.exists():
        if probe.is_symlink():  # a dangling symlink: mkdir would fail on it
            raise FileExistsError(errno.EEXIST, "is a dangling symbolic link", str(probe))
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{probe} is not a directory", str(p))
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "not writable" if probe == p else f"cannot be created: {probe} is not writable"
        raise PermissionError(errno.EACCES, what, str(p))
