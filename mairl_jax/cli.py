"""Command line: `python -m mairl_jax.cli --env gridworld --algo mairl --reward-input s --seed 0 --run-dir DIR`.

The only module that reads argv. `--preset` and `--env` pick the defaults (paper / tiny / cpu); every other
field can be overridden (`--train.iterations 100`). `--help` documents every field. Errors are one line,
exit code 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

import tyro

from mairl_jax.config import Config, preset_config


def auto_preset(env: str) -> str:
    """`paper` on a GPU or for GridWorld; `cpu` for MuJoCo envs on a CPU-only machine."""
    if env == "gridworld":
        return "paper"
    import jax

    return "paper" if jax.default_backend() == "gpu" else "cpu"


def parse(argv: list[str]) -> Config:
    """Two passes: env/preset/algo/seed choose the defaults, then tyro parses everything over them."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default="gridworld")
    pre.add_argument("--preset", default=None)
    pre.add_argument("--algo", default="mairl")
    known, _ = pre.parse_known_args(argv)
    preset = known.preset or auto_preset(known.env)
    from mairl_jax.baselines import dispatch

    default = preset_config(known.env, preset)
    if known.algo in dispatch.ALGOS:  # a baseline's own preset is the default, so command-line flags win over it
        default = dispatch.config_for(known.algo, known.env, preset)
    cfg = tyro.cli(Config, default=default, args=argv, description=__doc__)
    if cfg.run_dir is None:
        cfg = dataclasses.replace(cfg, run_dir=f"runs/{cfg.env}-{cfg.algo}-s{cfg.seed}")
    return cfg


def run_reported(fn, *extra_errors):
    """Runs fn() -> result, mapping the project's errors to one stderr line. Returns (result | None, exit code).

    Exit codes: 0 done, 2 bad input (config, demonstrations, checkpoints), 3 the run halted, 130 interrupted.
    """
    from mairl_jax.checkpoint import CheckpointError, ConfigMismatchError
    from mairl_jax.data import DemoError
    from mairl_jax.runner import RunError

    try:
        return fn(), 0
    except ConfigMismatchError as err:  # the whole diff, not only its first line
        print(f"error: {err}", file=sys.stderr)
        return None, 2
    except RunError as err:
        print(f"error: {str(err).splitlines()[0]}", file=sys.stderr)
        return None, 3
    except (DemoError, CheckpointError, ValueError, *extra_errors) as err:
        print(f"error: {str(err).splitlines()[0]}", file=sys.stderr)
        return None, 2
    except KeyboardInterrupt:
        print("interrupted: checkpoint written; run the same command to resume", file=sys.stderr)
        return None, 130


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    from mairl_jax.runner import run

    cfg = parse(sys.argv[1:] if argv is None else argv)
    if cfg.algo != "mairl":
        from mairl_jax.baselines import dispatch
        runner = dispatch.runner_for(cfg.algo)
    else:
        runner = run
    summary, code = run_reported(lambda: runner(cfg))
    if code:
        return code
    keys = ("normalized_return", "return_mean", "reward_pearson", "reward_epic", "wall_s", "state_digest")
    print("summary: " + " ".join(f"{k}={summary[k]}" for k in keys if k in summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
