"""Command line: `python -m mairl_jax.cli --env gridworld --algo mairl --reward-input s --seed 0 --run-dir DIR`.

The only module that reads argv. `--preset` and `--env` pick the defaults (paper / tiny / cpu); every other
field can be overridden (`--train.iterations 100`). `--help` documents every field; `--list-envs` prints the
registered env names. Every value is checked (`validate.check_config`), and the input files it names are read
(`validate.check_inputs`), and sizes that cannot fit the device are refused (`memory.check`), BEFORE anything is
written or compiled (and, with XLA's temporaries, once the training chunk is compiled, before it first runs:
`memory.check_compiled`); a failed run that wrote no checkpoint leaves the run directory as it found it (files it
created are removed again, a config.json it rewrote is put back), so fixing the flag and rerunning just works.
One process at a time per run directory (rundir.lock).
Rerunning a finished run says so in one line (exit 0); rerunning it with a raised `--train.iterations` extends it
from its last checkpoint.

Errors are one line on stderr. Exit codes (the same for `python -m mairl_jax.sweep`):
    0    done
    2    bad input: a config value out of range, bad demonstrations / reward map, a changed config, checkpoints
    3    the run halted (train.max_nonfinite non-finite policy updates in a row)
    4    the run directory cannot be created or written (a file is in the way, no permission, disk full, ...),
         another run holds it, or the device's memory ran out
    130  interrupted (Ctrl-C / SIGTERM): "checkpoint written" when one was, else "nothing written"
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import re
import signal
import sys
import typing
from pathlib import Path

import tyro

from mairl_jax.config import Config, env_family, preset_config

EXIT_OK, EXIT_BAD_INPUT, EXIT_HALTED, EXIT_IO, EXIT_INTERRUPTED = 0, 2, 3, 4, 130
PRESETS = typing.get_args(typing.get_type_hints(Config)["preset"])


def auto_preset(env: str) -> str:
    """`paper` for the GridWorld family (its only full-size preset); for control envs ours sized for the device:
    `gpu` on an accelerator, `cpu` on a CPU."""
    if env_family(env) == "gridworld":
        return "paper"
    import jax

    return "cpu" if jax.default_backend() == "cpu" else "gpu"


def parse(argv: list[str]) -> Config:
    """Two passes: env/preset/algo/seed choose the defaults, then tyro parses everything over them."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default="gridworld")
    pre.add_argument("--preset", default=None)
    pre.add_argument("--algo", default="mairl")
    known, _ = pre.parse_known_args(argv)
    if known.preset is not None and known.preset not in PRESETS:
        # Checked here: preset_config would build the paper defaults with preset='foo', and tyro accepts a
        # Literal value that equals the default it was given, so `--preset foo` would silently run `paper`.
        raise ValueError(f"--preset {known.preset}: must be one of {', '.join(PRESETS)}")
    preset = known.preset or auto_preset(known.env)
    from mairl_jax import algos
    from mairl_jax.baselines import dispatch

    algos.get(known.algo)  # checked here too: the defaults below are the algorithm's (one line for an unknown name)
    # the algorithm's own preset is the default, so command-line flags win over it
    default = dispatch.config_for(known.algo, known.env, preset)
    cfg = tyro.cli(Config, default=default, args=argv, description=f"{__doc__}\nAlgorithms (--algo): {', '.join(algos.names())}")
    if cfg.run_dir is None:
        cfg = dataclasses.replace(cfg, run_dir=f"runs/{cfg.env}-{cfg.algo}-s{cfg.seed}")
    return cfg


class RunDirGuard:
    """What a run directory held before a run, to tell what the run wrote and to undo it.

    `wrote_checkpoint()`: a new committed step under some checkpoints/ (the run has state worth keeping).
    `rollback()`: removes the files and directories that did not exist before (the compilation cache aside)
    and writes back every config.json and extend record (rundir.EXTENDING) that existed (as it was), so that a
    run that failed or was interrupted before its first checkpoint leaves nothing behind and an extend that did
    not get anywhere is undone (a run that settled an earlier killed extend gets its record back with the
    config.json it belongs to).
    """

    _STEP = re.compile(r"step_\d+$")
    _KEEP = ".jax_cache"

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.top_created = None  # the outermost directory the run will have to create
        p = self.root.absolute()
        while not p.exists():
            self.top_created, p = p, p.parent
        self.before = self._snapshot()
        self.configs = self._configs()

    def _configs(self) -> dict[Path, bytes]:
        """{relative path: bytes} of every config.json and extend record under the root (what an extend and
        rundir.settle_extension rewrite or remove)."""
        from mairl_jax.store.rundir import EXTENDING

        out = {}
        for rel, size in self.before.items():
            if rel.name in ("config.json", EXTENDING) and size >= 0:
                try:
                    out[rel] = (self.root / rel).read_bytes()
                except OSError:
                    pass
        return out

    def _snapshot(self) -> dict[Path, int]:
        """{relative path: size (-1 for a directory)} of everything under the root."""
        out = {}
        if not self.root.is_dir():
            return out
        for base, dirs, files in os.walk(self.root):
            dirs[:] = [d for d in dirs if d != self._KEEP]
            rel = Path(base).relative_to(self.root)
            for d in dirs:
                out[rel / d] = -1
            for f in files:
                try:
                    out[rel / f] = os.stat(Path(base) / f, follow_symlinks=False).st_size
                except OSError:
                    pass
        return out

    def _new(self) -> list[Path]:
        return [p for p in self._snapshot() if p not in self.before]

    @classmethod
    def _is_step(cls, rel: Path) -> bool:
        """rel is (inside) a committed checkpoint step: .../checkpoints/step_<n>[/...]."""
        parts = rel.parts
        return any(a == "checkpoints" and cls._STEP.match(b) for a, b in zip(parts, parts[1:]))

    def wrote_checkpoint(self) -> bool:
        return any(self._is_step(p) for p in self._new())

    def had_checkpoint(self) -> bool:
        return any(self._is_step(p) for p in self.before)

    def wrote_metrics(self) -> bool:
        after = self._snapshot()
        return any(p.name == "metrics.jsonl" and size > max(self.before.get(p, 0), 0) for p, size in after.items())

    def restore_configs(self) -> None:
        """Writes back each config.json and extend record that the run changed or removed (atomically)."""
        from mairl_jax.store.fsio import atomic_write_text

        for rel, content in self.configs.items():
            path = self.root / rel
            try:
                if path.read_bytes() == content:
                    continue
            except OSError:
                pass
            atomic_write_text(path, content.decode("utf-8"))

    def rollback(self) -> None:
        """Removes what is new since the snapshot (deepest first); never touches what existed before."""
        import shutil

        for rel in sorted(self._new(), key=lambda p: len(p.parts), reverse=True):
            path = self.root / rel
            try:
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()
            except FileNotFoundError:
                pass
        self.restore_configs()
        if self.top_created is not None:  # directories the run created above and at the root, if now empty
            p = self.root.absolute()
            while True:
                try:
                    p.rmdir()
                except OSError:
                    break
                if p == self.top_created:
                    break
                p = p.parent


def io_message(err: OSError, run_dir=None) -> str:
    """One line for an OSError: the path (or the run dir) and the reason."""
    where = err.filename if err.filename is not None else run_dir
    reason = err.strerror or str(err)
    if where is None:
        return f"cannot write: {reason}"
    return f"cannot write {where}: {reason}" + (f" (run directory {run_dir})" if run_dir and str(run_dir) not in
                                                 str(where) else "")


def run_reported(fn, *extra_errors, run_dir=None):
    """Runs fn() -> result, mapping the project's errors to one stderr line. Returns (result | None, exit code).

    Exit codes: see the module docstring (0 done, 2 bad input, 3 halted, 4 run dir not writable or busy, device
    memory exhausted, 130 interrupted). With `run_dir`, a failure (2, 4, 130, or any other exception) that wrote
    no checkpoint removes what the run created in run_dir and puts back every config.json it rewrote (a failed
    or interrupted extend leaves the run as it was), and an interrupt says whether a checkpoint was written.
    SIGTERM is an interrupt from the start (the loop then checkpoints on it). The run dir locks this run took
    (rundir.lock) are released at the end.
    """
    from mairl_jax.store import rundir

    guard = RunDirGuard(run_dir) if run_dir is not None else None
    try:
        with _sigterm_interrupts():
            return fn(), EXIT_OK
    except rundir.RunDirBusyError as err:  # another process owns the run dir: touch nothing of it
        print(f"error: {io_message(err, run_dir)}", file=sys.stderr)
        return None, EXIT_IO
    except BaseException as err:
        code = _report(err, guard, run_dir, extra_errors)
        if code == EXIT_HALTED:  # its metrics and checkpoints are the diagnosis: kept; an extend's config undone
            if guard is not None and not guard.wrote_checkpoint():
                guard.restore_configs()
            return None, code
        if guard is not None and not guard.wrote_checkpoint():
            guard.rollback()
        if code is None:
            raise
        return None, code
    finally:
        rundir.release()


def _report(err: BaseException, guard, run_dir, extra_errors) -> int | None:
    """Prints the one stderr line of a failed run; returns its exit code (None: not ours, re-raised)."""
    from mairl_jax.store.checkpoint import CheckpointError, CheckpointWriteError
    from mairl_jax.data.format import DemoError
    from mairl_jax.run.loop import RunError
    from mairl_jax.store.rundir import ConfigMismatchError

    first = str(err).splitlines()[0] if str(err) else type(err).__name__
    if isinstance(err, ConfigMismatchError):  # the whole diff, not only its first line
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(err, RunError):
        print(f"error: {first}", file=sys.stderr)
        return EXIT_HALTED
    if isinstance(err, CheckpointWriteError):  # disk full, ...: the previous checkpoint stays the resume point
        print(f"error: {first}", file=sys.stderr)
        return EXIT_IO
    if isinstance(err, (DemoError, CheckpointError, ValueError, *extra_errors)) and "RESOURCE_EXHAUSTED" not in first:
        print(f"error: {first}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(err, OSError):
        print(f"error: {io_message(err, run_dir)}", file=sys.stderr)
        return EXIT_IO
    if isinstance(err, KeyboardInterrupt):
        print(_interrupted(guard), file=sys.stderr)
        return EXIT_INTERRUPTED
    if isinstance(err, Exception) and "RESOURCE_EXHAUSTED" in first:  # XLA: the device's memory ran out
        print(f"error: out of device memory: {' '.join(first.split())[:300]} (lower --train.num-envs, "
              "--train.buffer-size or --train.eval-episodes)", file=sys.stderr)
        return EXIT_IO
    return None


def _interrupted(guard) -> str:
    """The line of an interrupted run: was a checkpoint written, is there one to resume from."""
    if guard is None:
        return "interrupted: run the same command to resume"
    if guard.wrote_checkpoint():
        return "interrupted: checkpoint written; run the same command to resume"
    started = guard.wrote_metrics()
    resume = "; the earlier checkpoints are kept (run the same command to resume)" if guard.had_checkpoint() else ""
    return (f"interrupted {'before the first checkpoint' if started else 'before training started'}; "
            f"nothing written{resume}")


@contextlib.contextmanager
def _sigterm_interrupts():
    """SIGTERM raises KeyboardInterrupt (as Ctrl-C) until the loop installs its own handler (loop.stop_signals),
    so that a run killed before its loop still restores its run dir. Only in the main thread."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    try:
        old = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def list_envs() -> list[str]:
    from envs import registry

    return registry.names()


def prepare(argv: list[str]) -> Config:
    """parse + every check that needs no run directory (raises ValueError / OSError with a one-line message)."""
    from mairl_jax.run import memory
    from mairl_jax import validate

    cfg = parse(argv)
    validate.check_config(cfg)
    validate.check_run_dir(cfg.run_dir)
    validate.check_inputs(cfg)
    memory.check(cfg)  # sizes that cannot fit the device: refused before anything is compiled
    return cfg


def checked(fn):
    """(fn(), 0), or (None, exit code) after one stderr line for bad input / an unusable run dir / Ctrl-C."""
    try:
        return fn(), EXIT_OK
    except ValueError as err:
        print(f"error: {str(err).splitlines()[0]}", file=sys.stderr)
        return None, EXIT_BAD_INPUT
    except OSError as err:
        print(f"error: {io_message(err)}", file=sys.stderr)
        return None, EXIT_IO
    except KeyboardInterrupt:
        print("interrupted before training started; nothing written", file=sys.stderr)
        return None, EXIT_INTERRUPTED


def runner_for(algo: str):
    """run(cfg) -> summary of a registered algorithm."""
    from mairl_jax.baselines import dispatch

    return dispatch.runner_for(algo)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--list-envs" in argv:
        print("\n".join(list_envs()))
        return EXIT_OK
    from mairl_jax.run import compile_cache
    from mairl_jax.store.rundir import finished_summary

    prepared, code = checked(lambda: compile_cache.pop_flag(argv))
    if code:
        return code
    argv, cache = prepared

    prepared, code = checked(lambda: (cfg := prepare(argv), finished_summary(cfg)))
    if code:
        return code
    cfg, done = prepared
    if done is not None:  # said before anything is built or compiled
        print(f"{cfg.run_dir}: already finished ({done['iterations']} iterations, summary.json); nothing to do "
              "(raise --train.iterations to extend it, --force-new to start over)", flush=True)
        return EXIT_OK
    runner, code = checked(lambda: runner_for(cfg.algo))
    if code:
        return code
    compile_cache.enable(cache)
    summary, code = run_reported(lambda: runner(cfg), run_dir=cfg.run_dir)
    if code:
        return code
    keys = ("normalized_return", "normalized_return_mean_action", "return_mean", "reward_pearson", "reward_epic",
            "wall_s", "compile_s", "state_digest")
    print("summary: " + " ".join(f"{k}={summary[k]}" for k in keys if k in summary), flush=True)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
