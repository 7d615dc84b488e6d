"""A finished (or interrupted) run directory opened for reuse: its config, env and newest good training state.

Shared by `reward.load` and `actor.load`. The state is restored by the checkpoint store training resumes
from (newest good step, damaged ones skipped), into the structure of the algorithm's fresh state; the template is
built abstractly (`jax.eval_shape` of the harness's init), so nothing is simulated or compiled to open a run.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax

from mairl_jax.checkpoint import CheckpointStore
from mairl_jax.config import Config, from_dict
from mairl_jax.inputs import load_expert

# algorithms whose run directory has no checkpointed networks (tabular GridWorld baselines)
NO_NETWORKS = ("maxent_irl", "lp_irl")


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


def read_config(run_dir: Path) -> Config:
    """The Config of a run dir (config.json); RunDirError if missing or unreadable."""
    path = run_dir / "config.json"
    if not path.is_file():
        raise RunDirError(f"error: {run_dir} is no run directory (no config.json)")
    try:
        return from_dict(json.loads(path.read_text()))
    except (ValueError, TypeError) as e:
        raise RunDirError(f"error: cannot read {path}: {e}") from None


def _template(cfg: Config, env, demos, expert):
    """The abstract fresh state of cfg.algo (shapes and dtypes only)."""
    from mairl_jax.baselines.dispatch import harness_for

    harness = harness_for(cfg, env, demos, expert)
    return jax.eval_shape(harness.init, jax.random.PRNGKey(cfg.seed))


def open_run(run_dir) -> SavedRun:
    """Opens run_dir: config.json -> env and the algorithm's state template -> the newest good checkpoint.

    Raises RunDirError (a one-line `error:` message) for a missing run dir, config or checkpoint, or an
    algorithm without checkpointed networks.
    """
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    if cfg.algo in NO_NETWORKS:
        raise RunDirError(f"error: {cfg.algo} runs keep no networks to load ({run_dir})")
    if not (run_dir / "checkpoints").is_dir():
        raise RunDirError(f"error: {run_dir} has no checkpoints/ (the run never saved a state)")
    if cfg.train.float64:  # the state was built with x64 on; its template must be too
        jax.config.update("jax_enable_x64", True)
    env, demos, expert = load_expert(cfg, None)
    template = _template(cfg, env, demos, expert)
    store = CheckpointStore(run_dir / "checkpoints", max_to_keep=cfg.train.keep_checkpoints)
    try:
        restored = store.restore_latest(template)
    finally:
        store.close()
    if restored is None:
        raise RunDirError(f"error: {run_dir / 'checkpoints'} holds no checkpoint")
    state = restored[1]
    return SavedRun(run_dir=run_dir, cfg=cfg, env=env, state=state, step=int(state.iteration))
