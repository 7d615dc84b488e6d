"""The host loop of a run: set-up, resume, jitted chunks, logging, checkpoints, final evaluation and files.

Writes into the run directory: config.json, metrics.jsonl, checkpoints/, demos.npz (GridWorld),
learning_curve.png, reward_heatmaps.png (GridWorld), summary.json.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import time
from pathlib import Path

import jax
import numpy as np

from envs import registry
from mairl_jax import checkpoint as ckpt
from mairl_jax import data, evaluate, plots
from mairl_jax.config import Config, to_dict
from mairl_jax.logging import JsonlSink, Progress
from mairl_jax.trainer import Mairl

EXPERTS_DIR = Path(__file__).resolve().parent.parent / "experiments" / "experts"


class RunError(RuntimeError):
    """A run cannot start or had to stop; the message is one line for the user."""


def make_env(cfg: Config):
    """The env of a config."""
    if cfg.env == "gridworld":
        return registry.make("gridworld", reward_map=cfg.reward_map, episode_length=cfg.demo_steps)
    return registry.make(cfg.env, backend=physics_backend(cfg), differentiable=cfg.train.gradient == "sim")


def make_eval_env(cfg: Config, env):
    """The env policies are scored on: `env` itself, except in `sim` mode, whose differentiable env runs MJX with
    one solver iteration; the demos and the expert's return come from the env's normal solver, so evaluate there."""
    if cfg.train.gradient != "sim":
        return env
    return make_env(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, gradient="model")))


def physics_backend(cfg: Config) -> str:
    """cfg.backend, with `auto` resolved: native MuJoCo on a CPU unless the sim gradient mode needs MJX."""
    if cfg.backend != "auto":
        return cfg.backend
    return "mjx" if cfg.train.gradient == "sim" or jax.default_backend() != "cpu" else "native"


def expert_demos(cfg: Config, env) -> data.Demonstrations:
    """Demonstrations: cfg.demos if given; GridWorld generates them from the soft-VI expert (seeded)."""
    spec = env.spec
    if cfg.demos is None and cfg.env == "gridworld":
        from envs import gridworld as gw
        episodes = gw.sample_episodes(gw.expert_policy(env, cfg.train.gamma), env, cfg.demo_seed,
                                      cfg.demo_episodes, cfg.demo_steps)
        return data.from_episodes("gridworld", episodes)
    if cfg.demos is None and hasattr(env, "generate_demos"):  # envs with a built-in expert generate their demos
        return env.generate_demos(cfg.demo_seed, cfg.demo_episodes)
    path = cfg.demos or EXPERTS_DIR / f"{cfg.env}.npz"
    if cfg.demos is None and not path.exists():
        raise ValueError(f"no demonstrations for {cfg.env} at {path}: run `make expert ENV={cfg.env}` "
                         "(GPU recommended) or pass --demos FILE")
    demos = data.load(path, obs_dim=spec.obs_dim, act_dim=spec.act_dim, env=cfg.env, discrete=spec.discrete)
    if demos.num_episodes > cfg.demo_episodes:
        demos = data.from_episodes(demos.env, [(*demos.episode(i), bool(demos.terminated[i]))
                                               for i in range(cfg.demo_episodes)])
    return demos


def reference_returns(cfg: Config, env, demos: data.Demonstrations, key) -> tuple[float, float]:
    """(expert_return, random_return) on the same evaluator as the policy (GridWorld) or from the expert's meta."""
    rand = float(np.mean(evaluate.random_returns(env, key, cfg.train.eval_episodes)))
    if cfg.env == "gridworld":
        from envs import gridworld as gw
        act = evaluate.tabular_act_fn(gw.expert_policy(env, cfg.train.gamma))
        return float(np.mean(evaluate.episode_returns(env, act, key, cfg.train.eval_episodes))), rand
    if hasattr(env, "expert_act_fn"):
        return float(np.mean(evaluate.episode_returns(env, env.expert_act_fn(), key, cfg.train.eval_episodes))), rand
    meta = EXPERTS_DIR / f"{cfg.env}_meta.json"
    if meta.exists():
        m = json.loads(meta.read_text())  # written by experiments/train_expert{,_cpu}.py
        return float(m["expert_return"]["mean"]), float(m["random_return"]["mean"])
    return float(np.mean(demos.returns())), rand


@dataclasses.dataclass
class _Stop:
    """Set by SIGTERM/SIGINT; the loop checkpoints and exits at the next chunk boundary."""

    requested: bool = False

    def __call__(self, signum, frame):
        self.requested = True


def prepare_run_dir(cfg: Config) -> Path:
    """Creates the run dir; refuses a config change unless --force-new (which clears the old run)."""
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg.force_new:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
        for name in ("metrics.jsonl", "summary.json", "config.json"):
            (run_dir / name).unlink(missing_ok=True)
    as_dict = to_dict(dataclasses.replace(cfg, force_new=False))
    ckpt.check_config(run_dir, as_dict)
    ckpt.write_config(run_dir, as_dict)
    return run_dir


def check_schedule(cfg: Config) -> None:
    """Refuses an iteration count that the jitted chunks cannot reach exactly (one-line RunError)."""
    t = cfg.train
    if t.iterations % t.iters_per_chunk:
        raise RunError(f"train.iterations ({t.iterations}) must be a multiple of train.iters_per_chunk ({t.iters_per_chunk})")


def resume(cfg: Config, fresh_state):
    """The run's state: the newest good checkpoint, else fresh_state (any pytree with an `iteration` field).

    Returns (state, CheckpointStore, JsonlSink with rows up to the state's iteration, wall seconds so far).
    """
    run_dir = Path(cfg.run_dir)
    store = ckpt.CheckpointStore(run_dir / "checkpoints", max_to_keep=cfg.train.keep_checkpoints)
    restored = store.restore_latest(fresh_state)
    state = fresh_state if restored is None else restored[1]
    if restored is not None:
        print(f"resumed from iteration {int(state.iteration)} ({run_dir / 'checkpoints'})", flush=True)
    sink = JsonlSink(run_dir / "metrics.jsonl", int(state.iteration) if restored else None, run_dir / "tensorboard")
    return state, store, sink, (sink.rows[-1]["wall_s"] if sink.rows else 0.0)


def run(cfg: Config) -> dict:
    """Trains (or resumes) the run of cfg to cfg.train.iterations, evaluates, writes files. Returns the summary."""
    t = cfg.train
    check_schedule(cfg)
    run_dir = prepare_run_dir(cfg)
    if t.float64:
        jax.config.update("jax_enable_x64", True)
    env = make_env(cfg)
    demos = expert_demos(cfg, env)
    if cfg.env == "gridworld":
        data.save(run_dir / "demos.npz", demos)
    expert = data.to_transitions(demos)
    algo = Mairl(cfg, env)
    key_init, key_eval = jax.random.split(jax.random.PRNGKey(cfg.seed))
    # jit: op-by-op MJX resets of N envs take over a minute on a CPU
    state, store, sink, wall0 = resume(cfg, jax.jit(algo.init)(key_init, expert))
    try:
        return _train_loop(cfg, algo, state, expert, store, sink, key_eval, wall0)
    finally:
        store.close()
        sink.close()


def _train_loop(cfg, algo, state, expert, store, sink, key_eval, wall0) -> dict:
    t = cfg.train
    chunk, eval_env = algo.make_chunk(), make_eval_env(cfg, algo.env)
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    progress, start, n_chunks = Progress(t.iterations, int(state.iteration)), time.time(), 0
    print(f"{cfg.env}/{cfg.algo}: compiling the training chunk ({t.iters_per_chunk} iterations of {t.num_envs} envs x "
          f"{t.horizon} steps); progress follows each chunk", flush=True)
    try:
        while int(state.iteration) < t.iterations:
            state, m = chunk(state, expert)
            n_chunks += 1
            it = int(state.iteration)
            returns = np.asarray(evaluate.policy_returns(eval_env, algo.policy, state.policy_params, state.norm,
                                                         jax.random.fold_in(key_eval, it), t.eval_episodes, False))
            row = metrics_row(state, m, returns, wall0 + time.time() - start, gridworld_reward_metrics(cfg, algo, state)[0])
            sink.write(row)
            progress.update(it, row)
            if int(state.nonfinite_streak) >= t.max_nonfinite:
                raise RunError(f"halted at iteration {it}: {int(state.nonfinite_streak)} non-finite policy updates in a "
                               f"row (grad_norm={row['grad_norm']}); last good checkpoint: step {store.steps()[-1] if store.steps() else 'none'}")
            out_of_time = budget_spent(t, time.time() - start, it)
            if stop.requested or out_of_time or n_chunks % t.checkpoint_every == 0 or it >= t.iterations:
                store.save(it, state, metrics={"return_mean": row["return_mean"]}, score=row["return_mean"])
            if stop.requested:
                raise KeyboardInterrupt
            if out_of_time:
                break
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return finalize(cfg, algo, state, sink, key_eval)


def budget_spent(t, elapsed_s: float, iteration: int) -> bool:
    """True when train.max_minutes is set, spent, and iterations remain (the loop then stops and finalizes)."""
    if t.max_minutes > 0 and elapsed_s > 60.0 * t.max_minutes and iteration < t.iterations:
        print(f"train.max_minutes ({t.max_minutes}) spent at iteration {iteration}: stopping early", flush=True)
        return True
    return False


def metrics_row(state, chunk_metrics: dict, returns, wall_s: float, extra: dict) -> dict:
    """One metrics.jsonl row after a chunk: counters, eval return, the chunk's last-iteration metrics, extras."""
    return {"iteration": int(state.iteration), "env_steps": int(state.env_steps), "wall_s": wall_s,
            "return_mean": float(np.mean(returns)), **{k: float(np.asarray(v)[-1]) for k, v in chunk_metrics.items()},
            **extra}


def gridworld_reward_metrics(cfg: Config, algo: Mairl, state) -> tuple[dict, np.ndarray | None]:
    """GridWorld: ({reward_pearson, reward_epic} of the EMA reward vs the true map, learned g [S, A]); else ({}, None)."""
    if cfg.env != "gridworld":
        return {}, None
    spec = algo.env.spec
    learned = evaluate.learned_state_reward(algo.disc, state.disc_ema, state.norm, spec.obs_dim, spec.act_dim)
    return evaluate.reward_recovery(algo.env.reward_map.reshape(-1), learned, cfg.train.gamma), learned


def finalize(cfg: Config, algo: Mairl, state, sink: JsonlSink, key_eval) -> dict:
    """Final evaluation (stochastic and mean action), plots and summary.json."""
    t, env, run_dir = cfg.train, make_eval_env(cfg, algo.env), Path(cfg.run_dir)
    demos_key, k_sto, k_det = jax.random.split(jax.random.fold_in(key_eval, 10**6), 3)
    expert_ret, random_ret = reference_returns(cfg, env, None if cfg.env == "gridworld" else expert_demos(cfg, env), demos_key)
    ret = {}
    for name, det, k in (("", False, k_sto), ("_mean_action", True, k_det)):
        ret[name] = np.asarray(evaluate.policy_returns(env, algo.policy, state.policy_params, state.norm, k,
                                                       t.eval_episodes, det))
    norm = lambda r: (r - random_ret) / (expert_ret - random_ret)
    summary = {
        "env": cfg.env, "algo": cfg.algo, "reward_input": cfg.reward_input, "seed": cfg.seed, "gradient": t.gradient,
        "iterations": int(state.iteration), "env_steps": int(state.env_steps),
        "wall_s": sink.rows[-1]["wall_s"] if sink.rows else 0.0,
        "return_mean": float(ret[""].mean()), "return_std": float(ret[""].std()),
        "return_mean_action": float(ret["_mean_action"].mean()),
        "expert_return": expert_ret, "random_return": random_ret,
        "normalized_return": float(norm(ret[""].mean())),
        "normalized_return_mean_action": float(norm(ret["_mean_action"].mean())),
        "nonfinite_updates": int(state.nonfinite), "state_digest": ckpt.state_digest(state),
    }
    plots.learning_curve(sink.rows, run_dir / "learning_curve.png",
                         keys=("return_mean", "reward_pearson", "disc_loss", "dyn_loss", "model_err"))
    recovery, learned = gridworld_reward_metrics(cfg, algo, state)
    summary.update(recovery)
    if learned is not None:
        plots.reward_heatmaps(env.reward_map, learned.mean(1).reshape(env.reward_map.shape),
                              run_dir / "reward_heatmaps.png", title=f"MAIRL({cfg.reward_input}) seed {cfg.seed}")
    if hasattr(env, "sys"):  # brax envs: one mean-action episode for brax's html viewer
        from envs.brax_envs import save_html
        states = evaluate.policy_episode(env, algo.policy, state.policy_params, state.norm, k_det)
        summary["rollout_html"] = save_html(str(run_dir / "rollout.html"), env, states)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
