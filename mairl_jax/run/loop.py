"""The one host loop of every algorithm: a `Harness` (the algorithm as functions of an explicit state) driven
chunk by chunk. MAIRL (`runner.harness`), MGAIL and the baselines (`baselines/*.harness`) run through `train`;
every seed of a sweep (`sweep`) goes through the same `drive`, `metrics_row`, checkpoint and `finalize`.

    train(cfg, env, demos, harness)   one run: resume -> drive -> finalize; returns the summary
      drive(...)                      the chunk loop: SIGTERM/SIGINT -> checkpoint -> KeyboardInterrupt (the CLI
                                      exits 130), checkpoints every train.checkpoint_every chunks, the
                                      train.max_minutes budget (stop at a chunk boundary, then finalize)
      chunk_row / metrics_row         one metrics.jsonl row (TensorBoard too, through JsonlSink)
      check_halt                      train.max_nonfinite non-finite updates in a row -> RunError (exit 3)
      finalize(...)                   final evaluation, learning_curve.png, reward_heatmaps.png (GridWorld),
                                      rollout.html (brax envs), summary.json

Like brax's `train(..., progress_fn)` the loop owns the schedule and calls back per chunk; like purejaxrl's
`make_train(config) -> train(rng)` an algorithm is a pure init/chunk pair over one state pytree.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import jax
import numpy as np

from mairl_jax.store.checkpoint import CheckpointStore
from mairl_jax.store.digest import state_digest
from mairl_jax import data
from mairl_jax.run import evaluate, memory, plots
from mairl_jax.config import Config
from mairl_jax.run.inputs import reference_returns
from mairl_jax.run.logging import JsonlSink, Progress


class RunError(RuntimeError):
    """A run cannot start or had to stop; the message is one line for the user."""


@dataclasses.dataclass(frozen=True)
class Program:
    """A Harness's unbound functions, for vmapping over seeds (the sweep): `data` is the same for every seed."""

    init: Callable[[jax.Array, Any], Any]
    """(key, data) -> fresh state."""
    chunk: Callable[[Any, Any], tuple[Any, dict]]
    """(state, data) -> (state, metrics {name: [K]}), jitted."""
    data: Any
    owner: Any = None
    """The algorithm object the functions belong to (e.g. the trainer.Mairl), for tools that inspect states."""


@dataclasses.dataclass(frozen=True, eq=False)
class Harness:
    """What the host loop needs from one algorithm (all functions of an explicit state)."""

    title: str
    """Plot title, e.g. 'GAIL' or 'MAIRL(s)'."""
    init: Callable[[jax.Array], Any]
    """key -> fresh state (jitted by the algorithm); the state has `iteration` and `env_steps` ([] int32)."""
    chunk: Callable[[Any], tuple[Any, dict]]
    """state -> (state, metrics {name: [K]}) over cfg.train.iters_per_chunk iterations (jitted, data bound)."""
    act_fn: Callable[[Any, bool], Callable]
    """(state, deterministic) -> act_fn(obs [E, do], key) -> action [E, da] for evaluate.episode_returns."""
    learned_reward: Optional[Callable[[Any], np.ndarray]] = None
    """GridWorld: state -> learned reward [S, A] (None: the method has no reward to recover)."""
    curve_keys: tuple[str, ...] = ("return_mean",)
    """metrics.jsonl keys drawn in learning_curve.png (reward_pearson is added after the first if learned)."""
    extra_summary: Optional[Callable[[Any], dict]] = None
    """state -> additional summary.json entries."""
    nonfinite_streak: Optional[Callable[[Any], Any]] = None
    """state -> [] int, consecutive skipped (non-finite) updates; None: no guard, the run never halts."""
    eval_env: Any = None
    """The env policies are scored on (None: the training env)."""
    program: Optional[Program] = None
    """The unbound init/chunk and their data, for the sweep's vmap (None: the algorithm cannot be swept)."""

    def scoring_env(self, env):
        return env if self.eval_env is None else self.eval_env

    def _jitted(self, env, key: tuple, make: Callable) -> Callable:
        """A jitted function of env cached on this harness (one compile per harness and env, shared by every seed
        of a sweep; the state is an argument, not a constant)."""
        cache = self.__dict__.setdefault("_cache", {})  # frozen dataclass: the cache lives in the instance dict
        key = (id(env), *key)
        if key not in cache:
            cache[key] = (env, jax.jit(make()))  # env kept alive so that id(env) stays unique
        return cache[key][1]

    def returns_pair(self, env, state, key_sampled, key_mean, episodes: int):
        """(sampled [episodes], mean action [episodes]) returns, in one program (evaluate.episode_returns_pair)."""
        fn = self._jitted(env, (episodes, "pair"), lambda: lambda s, k1, k2: evaluate.episode_returns_pair(
            env, self.act_fn(s, False), self.act_fn(s, True), k1, k2, episodes))
        return fn(state, key_sampled, key_mean)

    def compiled_chunk(self, state) -> tuple[Callable, float]:
        """(state -> chunk(state), compile seconds): the program's chunk compiled ahead of time for `state`, so
        compile time is measured apart from training; harnesses without a jitted program give (chunk, 0.0).
        memory.DoesNotFit (one line) if the compiled chunk cannot fit the device: refused before it runs."""
        fn = getattr(self.program, "chunk", None)
        if not hasattr(fn, "lower"):
            return self.chunk, 0.0
        t0 = time.time()
        compiled = fn.lower(state, self.program.data).compile()
        memory.check_compiled(compiled)  # XLA's temporaries included: what memory.check could not know
        data = self.program.data
        return (lambda s: compiled(s, data)), time.time() - t0

    def episode(self, env, state, key):
        """One mean-action episode's env states [episode_length, ...] (for brax's html viewer)."""
        fn = self._jitted(env, ("episode",), lambda: lambda s, k: evaluate.record_episode(
            env, self.act_fn(s, True), k))
        return fn(state, key)


# --- schedule, resume ---------------------------------------------------------------------------
def check_schedule(cfg: Config, error=RunError) -> None:
    """Refuses an iteration count that the jitted chunks cannot reach exactly (one-line error)."""
    t = cfg.train
    if t.iterations % t.iters_per_chunk:
        raise error(f"train.iterations ({t.iterations}) must be a multiple of train.iters_per_chunk ({t.iters_per_chunk})")


def restore(run_dir, keep: int, fresh_state, iteration: Callable[[Any], int] = lambda s: int(s.iteration)):
    """(state, CheckpointStore, restored?): the newest good checkpoint under run_dir/checkpoints, else fresh_state."""
    run_dir = Path(run_dir)
    store = CheckpointStore(run_dir / "checkpoints", max_to_keep=keep)
    restored = store.restore_latest(fresh_state)
    state = fresh_state if restored is None else restored[1]
    if restored is not None:
        print(f"resumed from iteration {iteration(state)} ({run_dir / 'checkpoints'})", flush=True)
    return state, store, restored is not None


def open_sink(run_dir, resumed_at: Optional[int]) -> tuple[JsonlSink, float]:
    """(metrics.jsonl + tensorboard/ sink keeping the rows up to resumed_at (None: a fresh run), wall s so far)."""
    run_dir = Path(run_dir)
    sink = JsonlSink(run_dir / "metrics.jsonl", resumed_at, run_dir / "tensorboard")
    return sink, (sink.rows[-1]["wall_s"] if sink.rows else 0.0)


def resume(cfg: Config, fresh_state):
    """The run's state: the newest good checkpoint, else fresh_state (any pytree with an `iteration` field).

    Returns (state, CheckpointStore, JsonlSink with rows up to the state's iteration, wall seconds so far).
    """
    state, store, restored = restore(cfg.run_dir, cfg.train.keep_checkpoints, fresh_state)
    sink, wall0 = open_sink(cfg.run_dir, int(state.iteration) if restored else None)
    return state, store, sink, wall0


def budget_spent(t, elapsed_s: float, iteration: int) -> bool:
    """True when train.max_minutes is set, spent, and iterations remain (the loop then stops and finalizes)."""
    if t.max_minutes > 0 and elapsed_s > 60.0 * t.max_minutes and iteration < t.iterations:
        print(f"train.max_minutes ({t.max_minutes}) spent at iteration {iteration}: stopping early", flush=True)
        return True
    return False


def save_checkpoint(store, iteration: int, state, score: float) -> None:
    store.save(iteration, state, metrics={"return_mean": score}, score=score)


# --- the chunk loop --------------------------------------------------------------------------------------------
class Stop:
    """SIGTERM/SIGINT handler: records the request; the loop checkpoints and stops at the next chunk boundary."""

    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        self.requested = True


@contextlib.contextmanager
def stop_signals():
    """Installs a Stop for SIGTERM and SIGINT for the duration; restores the previous handlers."""
    stop = Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def compiling_message(cfg: Config) -> str:
    t = cfg.train
    return (f"{cfg.env}/{cfg.algo}: compiling the training chunk ({t.iters_per_chunk} iterations of {t.num_envs} envs "
            f"x {t.horizon} steps); progress follows each chunk")


def drive(t, state, prepare: Callable, iteration: Callable[[Any], int], on_chunk: Callable, save: Optional[Callable],
          message: str = "", clock0: Optional[float] = None):
    """Runs chunks until t.iterations. Returns (state, seconds spent since clock0, default the call).

    `message` is printed once the signal handlers are in place (from then on SIGTERM/SIGINT checkpoint); then
    prepare(state) -> step compiles the chunk (ahead of time, so compile time is apart from the first chunk's).

    step(state) -> (state, metrics); on_chunk(state, metrics, iteration, elapsed()) -> score writes the rows and
    the progress line and may raise (RunError: halt); save(iteration, state, score) (None: no checkpoints) runs
    every t.checkpoint_every chunks, after the last one, when the budget is spent and on SIGTERM/SIGINT, which
    then raise KeyboardInterrupt.
    """
    start, n_chunks = time.time() if clock0 is None else clock0, 0
    elapsed = lambda: time.time() - start
    with stop_signals() as stop:
        if message:
            print(message, flush=True)
        step = prepare(state) if iteration(state) < t.iterations else None
        while iteration(state) < t.iterations:
            state, m = step(state)
            n_chunks += 1
            it = iteration(state)
            score = on_chunk(state, m, it, elapsed)
            out_of_time = budget_spent(t, elapsed(), it)
            if save is not None and (stop.requested or out_of_time or n_chunks % t.checkpoint_every == 0
                                     or it >= t.iterations):
                save(it, state, score)
            if stop.requested:
                raise KeyboardInterrupt
            if out_of_time:
                break
    return state, elapsed()


def metrics_row(iteration: int, env_steps: int, chunk_metrics: dict, returns, wall_s: float, extra: dict) -> dict:
    """One metrics.jsonl row after a chunk: counters, eval returns (returns: (sampled [E], mean action [E]), or
    None between evaluations), the chunk's last-iteration metrics, extras."""
    scores = {} if returns is None else {"return_mean": float(np.mean(returns[0])),
                                         "return_mean_action": float(np.mean(returns[1]))}
    return {"iteration": int(iteration), "env_steps": int(env_steps), "wall_s": wall_s, **scores,
            **{k: float(np.asarray(v)[-1]) for k, v in chunk_metrics.items()}, **extra}


def eval_due(t, iteration: int) -> bool:
    """Whether the chunk ending at `iteration` is evaluated: every t.eval_every chunks, and the last one."""
    return (iteration // t.iters_per_chunk) % t.eval_every == 0 or iteration >= t.iterations


def recovers_reward(env, harness: Harness) -> bool:
    """Reward recovery is measured: the method learns a reward and the env has a true reward map (GridWorld)."""
    return harness.learned_reward is not None and hasattr(env, "reward_map")


def reward_metrics(cfg: Config, env, harness: Harness, state) -> tuple[dict, Optional[np.ndarray]]:
    """({reward_pearson, reward_epic}, learned [S, A]) where recovers_reward, else ({}, None)."""
    if not recovers_reward(env, harness):
        return {}, None
    learned = np.asarray(harness.learned_reward(state))  # its own dtype: MAIRL's float32, the baselines' float64
    return evaluate.reward_recovery(env.reward_map.reshape(-1), learned, cfg.train.gamma), learned


def chunk_row(cfg: Config, env, harness: Harness, state, chunk_metrics: dict, returns, wall_s: float) -> dict:
    """metrics_row of one run's state (with the reward recovery where measured)."""
    return metrics_row(state.iteration, state.env_steps, chunk_metrics, returns, wall_s,
                       reward_metrics(cfg, env, harness, state)[0])


def halt_reason(t, streak: int) -> Optional[str]:
    """'N non-finite policy updates in a row' once the streak reaches train.max_nonfinite, else None."""
    return f"{streak} non-finite policy updates in a row" if streak >= t.max_nonfinite else None


def check_halt(t, harness: Harness, state, row: dict, store) -> None:
    """RunError (exit 3) after train.max_nonfinite non-finite updates in a row (algorithms with a guard)."""
    if harness.nonfinite_streak is None:
        return
    reason = halt_reason(t, int(harness.nonfinite_streak(state)))
    if reason is not None:
        steps = store.steps()
        raise RunError(f"halted at iteration {int(state.iteration)}: {reason} (grad_norm={row.get('grad_norm')}); "
                       f"last good checkpoint: step {steps[-1] if steps else 'none'}")


def train(cfg: Config, env, demos, harness: Harness) -> dict:
    """Trains (or resumes from run_dir/checkpoints) to cfg.train.iterations, evaluates, writes the run files."""
    t = cfg.train
    check_schedule(cfg)
    clock0 = time.time()
    key_init, key_eval = jax.random.split(jax.random.PRNGKey(cfg.seed))
    # The chunk compiles in a thread (for the state's shapes) while init compiles and runs: XLA releases the
    # GIL, so on a many-core host a cold start's first chunk comes one compile sooner.
    pool = concurrent.futures.ThreadPoolExecutor(1)
    compiling = pool.submit(harness.compiled_chunk, jax.eval_shape(harness.init, key_init))
    # jit (inside harness.init): op-by-op MJX resets of N envs take over a minute on a CPU
    state, store, sink, wall0 = resume(cfg, harness.init(key_init))
    # the stream is looked up now: Progress's default is the sys.stdout of import time (not a later redirection)
    eval_env, progress = harness.scoring_env(env), Progress(t.iterations, int(state.iteration), sys.stdout)

    def prepare(state):
        step, compile_s = compiling.result()
        progress.compiled(compile_s)
        return step

    def on_chunk(state, m, it, elapsed):
        returns = None
        if eval_due(t, it):
            keys = jax.random.split(jax.random.fold_in(key_eval, it))
            returns = [np.asarray(r) for r in harness.returns_pair(eval_env, state, *keys, t.eval_episodes)]
        row = chunk_row(cfg, env, harness, state, m, returns, wall0 + elapsed())
        sink.write(row)
        progress.update(it, row)
        check_halt(t, harness, state, row, store)
        return row.get("return_mean")

    try:
        state, _ = drive(t, state, prepare, lambda s: int(s.iteration), on_chunk,
                         lambda it, s, score: save_checkpoint(store, it, s, score), compiling_message(cfg), clock0)
        return finalize(cfg, env, demos, state, harness, sink.rows, key_eval, compile_s=progress.compile_s)
    finally:
        pool.shutdown(wait=False)
        store.close()
        sink.close()


# --- the end of a run ------------------------------------------------------------------------------------------
def final_eval_keys(key_eval):
    """(reference, sampled, mean action) keys of the final evaluation."""
    return jax.random.split(jax.random.fold_in(key_eval, 10**6), 3)


def finalize(cfg: Config, env, demos, state, harness: Harness, rows: list, key_eval, returns=None,
             compile_s: float = 0.0, rollout: bool = True) -> dict:
    """Final evaluation (sampled and mean action; `returns` = (sampled [E], mean [E]) when already computed, as
    the sweep does for all seeds at once), plots and summary.json; returns the summary. rollout: record
    rollout.html (brax envs; one more episode: the sweep records its first seed's only)."""
    t, run_dir = cfg.train, Path(cfg.run_dir)
    eval_env = harness.scoring_env(env)
    k_ref, k_sto, k_det = final_eval_keys(key_eval)
    expert_ret, random_ret = reference_returns(cfg, eval_env, demos, k_ref)
    if returns is None:
        returns = harness.returns_pair(eval_env, state, k_sto, k_det, t.eval_episodes)
    ret = {False: np.asarray(returns[0]), True: np.asarray(returns[1])}
    norm = lambda r: float((r - random_ret) / (expert_ret - random_ret))
    summary = {
        "env": cfg.env, "algo": cfg.algo, "reward_input": cfg.reward_input, "seed": cfg.seed,
        "iterations": int(state.iteration), "env_steps": int(state.env_steps),
        "wall_s": rows[-1]["wall_s"] if rows else 0.0, "compile_s": compile_s,
        "return_mean": float(ret[False].mean()), "return_std": float(ret[False].std()),
        "return_mean_action": float(ret[True].mean()),
        "expert_return": expert_ret, "random_return": random_ret,
        "normalized_return": norm(ret[False].mean()), "normalized_return_mean_action": norm(ret[True].mean()),
        "state_digest": state_digest(state), "demos_digest": data.digest(demos),
    }
    if harness.extra_summary is not None:
        summary.update(harness.extra_summary(state))
    learns = harness.learned_reward is not None
    keys = harness.curve_keys[:1] + (("reward_pearson",) if learns else ()) + harness.curve_keys[1:]
    plots.learning_curve(rows, run_dir / "learning_curve.png", keys=keys)
    recovery, learned = reward_metrics(cfg, env, harness, state)
    summary.update(recovery)
    if learned is not None:
        plots.reward_heatmaps(env.reward_map, learned.mean(1).reshape(env.reward_map.shape),
                              run_dir / "reward_heatmaps.png", title=f"{harness.title} seed {cfg.seed}")
    if rollout and hasattr(eval_env, "sys"):  # brax envs: one mean-action episode for brax's html viewer
        from envs.brax_envs import save_html
        summary["rollout_html"] = save_html(str(run_dir / "rollout.html"), eval_env,
                                            harness.episode(eval_env, state, k_det))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
