"""A finished (or interrupted) run directory opened for reuse: its config, env and newest good training state.

Shared by `reward.load` and `actor.load`. The state is restored by the checkpoint store training resumes
from (newest good step, damaged ones skipped), into the structure of the algorithm's fresh state; the template is
built abstractly (`jax.eval_shape` of the harness's init), so nothing is simulated or compiled to open a run.

Opening a run never writes into its directory (the store is opened read-only): a damaged newest step is skipped
for an older good one and left where it is (setting it aside is the trainer's job, on resume), so a read-only run
dir loads too. Sweep directories: a seed dir (`<point>/seed_<k>`) loads seed k's slice of the grid point's
vmapped checkpoint (`<point>/checkpoints`); the grid point itself is refused with one line naming its seed dirs.
"""
from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, Optional

import jax

from mairl_jax import algos
from mairl_jax.store.checkpoint import CheckpointError, CheckpointStore, CheckpointWarning
from mairl_jax.config import Config, from_dict
from mairl_jax.run.inputs import load_expert


class RunDirError(ValueError):
    """A run directory cannot be opened for reuse (one-line message starting with 'error:')."""


@dataclasses.dataclass(frozen=True)
class SavedRun:
    """cfg: the run's Config (config.json); env: its training env; state: the newest good checkpoint's state
    (TrainState for mairl / mgail, adversarial_ppo.AdvState for gail / airl / gan_gcl, bc.BcState for bc); step: its
    iteration."""

    run_dir: Path
    cfg: Config
    env: Any
    state: Any
    step: int

    @property
    def norm(self):
        """The expert normaliser the run's networks take their inputs through."""
        return self.state.ppo.norm if hasattr(self.state, "ppo") else self.state.norm

    @property
    def policy_params(self):
        return self.state.ppo.policy_params if hasattr(self.state, "ppo") else self.state.policy_params


def _read_json(path: Path):
    """The JSON value of a file; RunDirError (one line) if unreadable."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise RunDirError(f"error: cannot read {path}: {' '.join(str(e).split())}") from None


def read_config(run_dir: Path) -> Config:
    """The Config of a run dir (config.json); RunDirError if missing or unreadable (a sweep's grid point: one line
    naming its seed dirs)."""
    path = run_dir / "config.json"
    if not path.is_file():
        raise RunDirError(f"error: {run_dir} is no run directory (no config.json)")
    raw = _read_json(path)
    if isinstance(raw, dict) and "sweep" in raw and "config" in raw:
        raise RunDirError(f"error: {run_dir} is a sweep's grid point, not one run; load one of its seed dirs: "
                          f"{_seed_dirs(run_dir)}")
    try:
        if not isinstance(raw, dict):
            raise TypeError(f"expected a JSON object, found {type(raw).__name__}")
        return from_dict(raw)
    except (ValueError, TypeError, AttributeError) as e:
        raise RunDirError(f"error: cannot read {path}: {' '.join(str(e).split())}") from None


def _seed_dirs(point: Path) -> str:
    """'P/seed_0, P/seed_1' (the seed dirs that exist) or a note that there are none."""
    dirs = sorted((p for p in point.glob("seed_*") if p.is_dir() and p.name[5:].isdigit()),
                  key=lambda p: int(p.name[5:]))
    return ", ".join(str(p) for p in dirs) if dirs else "(none exists yet)"


def _sweep_point(run_dir: Path) -> Optional[dict]:
    """The grid point record (config.json of the parent) if run_dir is a sweep's seed dir, else None."""
    parent = run_dir.parent / "config.json"
    if not (run_dir.name.startswith("seed_") and run_dir.name[5:].isdigit() and parent.is_file()):
        return None
    raw = _read_json(parent)
    return raw if isinstance(raw, dict) and "sweep" in raw and "config" in raw else None


def _template(cfg: Config, env, demos, expert):
    """The abstract fresh state of cfg.algo (shapes and dtypes only)."""
    from mairl_jax.baselines.dispatch import harness_for

    harness = harness_for(cfg, env, demos, expert)
    return jax.eval_shape(harness.init, jax.random.PRNGKey(cfg.seed))


def _sweep_template(cfg: Config, env, demos, expert, computed: int):
    """The abstract vmapped state [computed seeds, ...] of a sweep's grid point (sweep.program.SeedSweep.init)."""
    from mairl_jax.baselines.dispatch import harness_for

    program = harness_for(cfg, env, demos, expert).program
    if program is None:
        raise RunDirError(f"error: {cfg.algo} sweeps are not loadable (no vmappable program)")
    keys = jax.ShapeDtypeStruct((computed, *jax.random.PRNGKey(0).shape), jax.numpy.uint32)  # one init key per seed
    return jax.eval_shape(jax.vmap(program.init, in_axes=(0, None)), keys, program.data)


def _restore(ckpt_dir: Path, template, keep: int):
    """(step, state) of the newest good step under ckpt_dir, read-only; RunDirError if none."""
    if not ckpt_dir.is_dir():
        raise RunDirError(f"error: {ckpt_dir.parent} has no checkpoints/ (the run never saved a state)")
    store = CheckpointStore(ckpt_dir, max_to_keep=keep, read_only=True)
    try:
        with warnings.catch_warnings():  # a skipped step is said once, in one line, below
            warnings.simplefilter("ignore", CheckpointWarning)
            newest = store.steps()[-1] if store.steps() else None
            restored = store.restore_latest(template)
    except CheckpointError as e:
        raise RunDirError(f"error: {e}") from None
    finally:
        store.close()
    if restored is None:
        raise RunDirError(f"error: {ckpt_dir} holds no checkpoint")
    if restored[0] != newest:
        warnings.warn(f"{ckpt_dir}: step {newest} is damaged; loaded step {restored[0]}", CheckpointWarning,
                      stacklevel=3)
    return restored


def open_run(run_dir) -> SavedRun:
    """Opens run_dir: config.json -> env and the algorithm's state template -> the newest good checkpoint.

    Writes nothing into run_dir. Raises RunDirError (a one-line `error:` message) for a missing run dir, config or
    checkpoint, a sweep's grid point, or an algorithm without checkpointed networks.
    """
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    if cfg.algo not in algos.REGISTRY:  # e.g. a run of an algorithm registered by another program
        raise RunDirError(f"error: {run_dir}: algo {cfg.algo!r} is not registered (registered: "
                          f"{', '.join(algos.names())})")
    if not algos.REGISTRY[cfg.algo].has_networks:
        raise RunDirError(f"error: {cfg.algo} runs keep no networks to load ({run_dir})")
    point = _sweep_point(run_dir) if not (run_dir / "checkpoints").is_dir() else None
    if cfg.train.float64:  # the state was built with x64 on; its template must be too
        jax.config.update("jax_enable_x64", True)
    env, demos, expert = load_expert(cfg, None)
    if point is None:
        _, state = _restore(run_dir / "checkpoints", _template(cfg, env, demos, expert), cfg.train.keep_checkpoints)
    else:
        state = _seed_slice(run_dir, cfg, env, demos, expert, point)
    return SavedRun(run_dir=run_dir, cfg=cfg, env=env, state=state, step=int(state.iteration))


def _seed_slice(run_dir: Path, cfg: Config, env, demos, expert, point: dict):
    """Seed k's state (run_dir = <point>/seed_k) from the grid point's vmapped checkpoint."""
    k = int(run_dir.name[5:])
    computed = int(point["sweep"].get("computed_seeds") or point["sweep"]["seeds"])
    if k >= computed:
        raise RunDirError(f"error: {run_dir}: the sweep computed seeds 0..{computed - 1} only")
    template = _sweep_template(dataclasses.replace(cfg, seed=0), env, demos, expert, computed)
    _, state = _restore(run_dir.parent / "checkpoints", template, cfg.train.keep_checkpoints)
    return jax.tree_util.tree_map(lambda x: x[k], state)
