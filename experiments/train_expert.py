"""Train a brax-PPO expert on the MJX backend and record demonstrations through OUR BraxEnv.

    python -m experiments.train_expert --env halfcheetah [ant ...] [--num-timesteps N] [--episodes 50]
        [--out-dir mairl_jax/data/experts] [--out FILE.npz] [--max-train-minutes 3.0] [--tiny]

Per env, writes under --out-dir:
  <env>.npz             demonstrations (mairl_jax.data format 1; float32, compressed): --episodes episodes of
                        the deterministic (mean) policy, at most --episode-length steps each, recorded with
                        envs.brax_envs.BraxEnv (pre-reset final obs kept, termination vs truncation split)
  <env>_meta.json       expert / random-policy return mean and std over the recorded episodes, PPO settings,
                        steps actually trained, eval curve, wall times, device, library versions
  <env>_ppo_params.pkl  brax.io.model params (normalizer, policy, value) to re-record without retraining
  <env>_expert.html     brax viewer of the first expert episode (skipped, with a warning, if rendering fails)

PPO hyperparameters are brax's published ones for these envs (brax training notebook: halfcheetah and ant;
published num_timesteps 50M for both), with num_timesteps cut to 30M and 6 evals to fit a few GPU minutes.
`--max-train-minutes` (default 3, compile included) is a wall-clock guard: PPO is stopped at the first eval
boundary past the budget and the latest parameters are used (meta: ppo.stopped_early, ppo.trained_steps).

GPU budget, estimated (not measured: this script was only run on CPU). MJX is launch-bound at these batch
sizes, a few ms per 5-substep env step of the whole batch. One PPO training step is 327,680 env steps
(halfcheetah: 8 sequential unrolls of 20 steps on 2048 envs; ant: 16 unrolls of 5 on 4096 envs), ~0.6-1.5 s,
so ~2-5e5 env steps/s; each eval is 1000 sequential steps of 128 envs, ~3-8 s. 30M steps + 6 evals is then
~1.5-3 min, plus 0.5-1.5 min of compile (hence the 3-minute guard), then ~0.5-1 min to record 2 x 50 episodes
of 1000 steps: <= ~4 min per env on one H100. If the guard does not trigger, a larger --num-timesteps (brax
used 50M) gives a better expert.

Compatibility: brax 0.14.2's PPO calls `jax.device_put_replicated`, which jax >= 0.10 removed (brax issue
#671); `_install_jax_compat()` puts back an equivalent built from public APIs before training.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
from mairl_jax.run.inputs import EXPERTS_DIR

# Brax's published PPO settings (brax/notebooks/training.ipynb), MJX backend. num_timesteps and num_evals are
# ours (budget); the rest is as published.
PPO_CONFIGS = {
    "halfcheetah": dict(
        num_timesteps=30_000_000, num_evals=6, reward_scaling=1.0, episode_length=1000,
        normalize_observations=True, action_repeat=1, unroll_length=20, num_minibatches=32,
        num_updates_per_batch=8, discounting=0.95, learning_rate=3e-4, entropy_cost=1e-3, num_envs=2048,
        batch_size=512, seed=3,
    ),
    "ant": dict(
        num_timesteps=30_000_000, num_evals=6, reward_scaling=10.0, episode_length=1000,
        normalize_observations=True, action_repeat=1, unroll_length=5, num_minibatches=32,
        num_updates_per_batch=4, discounting=0.97, learning_rate=3e-4, entropy_cost=1e-2, num_envs=4096,
        batch_size=2048, seed=1,
    ),
}
# Smoke-test settings for CPU: a few thousand steps, short episodes.
TINY_OVERRIDES = dict(
    num_timesteps=2_048, num_evals=2, episode_length=64, unroll_length=8, num_minibatches=4,
    num_updates_per_batch=1, num_envs=16, batch_size=16, num_eval_envs=4,
)
TINY_EPISODES, TINY_EPISODE_LENGTH = 2, 20


class _StopTraining(Exception):
    """Raised from progress_fn when the wall-clock budget is spent."""


def _install_jax_compat() -> None:
    """Restore jax.device_put_replicated (removed in jax 0.10) that brax 0.14's PPO still calls."""
    try:
        jax.device_put_replicated  # noqa: B018  (raises AttributeError where removed)
        return
    except AttributeError:
        pass
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    def device_put_replicated(x, devices):
        devices = list(devices)
        sharding = NamedSharding(Mesh(np.array(devices), ("_replica",)), PartitionSpec("_replica"))

        def put(leaf):
            leaf = jnp.asarray(leaf)
            return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices),) + leaf.shape), sharding)

        return jax.tree_util.tree_map(put, x)

    jax.device_put_replicated = device_put_replicated


def ppo_config(env_name: str, num_timesteps: int | None, tiny: bool, num_evals: int | None = None) -> dict:
    cfg = dict(PPO_CONFIGS[env_name])
    cfg.setdefault("num_eval_envs", 128)
    cfg["deterministic_eval"] = True  # the demonstrations use the mean policy: report that
    if tiny:
        cfg.update(TINY_OVERRIDES)
    if num_timesteps is not None:
        cfg["num_timesteps"] = int(num_timesteps)
    if num_evals is not None:
        cfg["num_evals"] = int(num_evals)
    return cfg


def train_ppo(env, cfg: dict, max_train_minutes: float | None, log=print):
    """Run brax PPO on `env` (a raw brax env). Returns (make_policy, params, info dict)."""
    from brax.training.agents.ppo import train as ppo

    _install_jax_compat()
    t0 = time.perf_counter()
    latest = {}
    curve = []

    def policy_params_fn(step, make_policy, params):
        latest.update(step=int(step), make_policy=make_policy, params=params)

    def progress_fn(step, metrics):
        elapsed = time.perf_counter() - t0
        row = {"step": int(step), "wall_s": round(elapsed, 1)}
        for k in ("eval/episode_reward", "eval/episode_reward_std", "eval/sps", "training/sps"):
            if k in metrics:
                row[k.split("/", 1)[1] if k.startswith("eval/") else k] = float(metrics[k])
        curve.append(row)
        log(f"  ppo step {row['step']:>11,d}  eval return {row.get('episode_reward', float('nan')):9.1f}"
            f" +- {row.get('episode_reward_std', float('nan')):7.1f}  wall {elapsed:7.1f}s"
            + (f"  train sps {row['training/sps']:,.0f}" if "training/sps" in row else ""))
        over_budget = max_train_minutes is not None and elapsed > 60.0 * max_train_minutes
        if over_budget and 0 < step < cfg["num_timesteps"]:
            raise _StopTraining

    kwargs = dict(cfg)
    stopped_early = False
    try:
        make_policy, params, _ = ppo.train(
            environment=env, progress_fn=progress_fn, policy_params_fn=policy_params_fn, **kwargs
        )
        trained_steps = latest.get("step", cfg["num_timesteps"])
    except _StopTraining:
        stopped_early = True
        make_policy, params, trained_steps = latest["make_policy"], latest["params"], latest["step"]
        log(f"  wall-clock budget of {max_train_minutes} min spent: stopped at {trained_steps:,d} steps")
    info = dict(train_wall_s=time.perf_counter() - t0, trained_steps=int(trained_steps),
                stopped_early=stopped_early, eval_curve=curve)
    return make_policy, params, info


def make_recorder(env, make_policy, episodes: int):
    """A jitted fn(params, use_random, key) -> per-step records of `episodes` envs rolled in parallel for
    env.spec.episode_length steps through BraxEnv.step, acting with the deterministic policy of `params` or,
    if use_random, uniform actions in [-1, 1]. One compile serves both the expert and the random policy."""
    steps = env.spec.episode_length
    act_dim = env.spec.act_dim

    def act(params, use_random, obs, key):
        a_policy = make_policy(params, deterministic=True)(obs, key)[0]
        a_random = jax.random.uniform(key, (obs.shape[0], act_dim), minval=-1.0, maxval=1.0)
        return jnp.clip(jnp.where(use_random, a_random, a_policy), -1.0, 1.0)

    def rollout(params, use_random, key):
        key_reset, key_act = jax.random.split(key)
        state0 = jax.vmap(env.reset)(jax.random.split(key_reset, episodes))

        def body(state, key_t):
            action = act(params, use_random, state.obs, key_t)
            x0 = jax.tree_util.tree_map(lambda a: a[0], state.inner.pipeline_state.x)
            nstate, out = jax.vmap(env.step)(state, action)
            rec = dict(obs=state.obs, act=action, rew=out.reward, next_obs=out.next_obs, term=out.term,
                       done=jnp.maximum(out.term, out.trunc), x0=x0)
            return nstate, rec

        return jax.lax.scan(body, state0, jax.random.split(key_act, steps))[1]

    return jax.jit(rollout)


def first_episodes(rec) -> list:
    """Per-step records [T, E, ...] (obs, next_obs, act, rew, term, done) -> each env's FIRST episode (up to its
    first term/trunc) as (obs [L+1, do], act [L, da], rew [L], terminated) float32 numpy."""
    rec = jax.device_get(rec)
    steps, episodes = rec["done"].shape
    eps = []
    for e in range(episodes):
        done = np.nonzero(rec["done"][:, e] > 0)[0]
        length = int(done[0]) + 1 if done.size else steps
        obs = np.concatenate([rec["obs"][:length, e], rec["next_obs"][length - 1:length, e]], 0)
        eps.append((obs.astype(np.float32), rec["act"][:length, e].astype(np.float32),
                    rec["rew"][:length, e].astype(np.float32), bool(rec["term"][length - 1, e] > 0)))
    return eps


def split_episodes(rec) -> tuple[list, list]:
    """first_episodes of the records, plus env 0's per-step x states."""
    rec = jax.device_get(rec)
    eps = first_episodes(rec)
    first_len = eps[0][1].shape[0]
    xs = [SimpleNamespace(x=jax.tree_util.tree_map(lambda a, t=t: a[t], rec["x0"])) for t in range(first_len)]
    return eps, xs


def returns_stats(episodes) -> dict:
    rets = np.array([float(np.sum(r)) for _, _, r, _ in episodes])
    lens = np.array([a.shape[0] for _, a, _, _ in episodes])
    return dict(mean=float(rets.mean()), std=float(rets.std()), min=float(rets.min()), max=float(rets.max()),
                mean_length=float(lens.mean()), terminated=int(sum(t for *_, t in episodes)),
                episodes=len(episodes))


def save_demos(path: str, env_name: str, episodes) -> None:
    """mairl_jax.data format 1 (via the data module if present, else the same layout written directly)."""
    try:
        from mairl_jax import data as mdata
    except ImportError:
        mdata = None
    if mdata is not None and hasattr(mdata, "from_episodes") and hasattr(mdata, "save"):
        mdata.save(path, mdata.from_episodes(env_name, episodes))
        return
    obs, act, rew, term = zip(*episodes)
    np.savez_compressed(
        path,
        format_version=np.array(1, np.int64),
        env=np.array(env_name, dtype=np.str_),
        ep_len=np.array([a.shape[0] for a in act], np.int64),
        obs=np.concatenate(obs).astype(np.float32),
        act=np.concatenate(act).astype(np.float32),
        rew=np.concatenate(rew).astype(np.float32),
        terminated=np.array(term, bool),
    )


def _device_str() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


def _versions() -> dict:
    out = {"python": sys.version.split()[0], "jax": jax.__version__}
    for mod in ("brax", "mujoco", "flax", "optax"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover - informational only
            out[mod] = None
    try:
        from mujoco import mjx  # noqa: F401
        import importlib.metadata as md
        out["mujoco-mjx"] = md.version("mujoco-mjx")
    except Exception:
        out["mujoco-mjx"] = None
    return out


def run_one(env_name: str, args, log=print) -> dict:
    from brax.io import model as brax_model

    from envs.brax_envs import BraxEnv

    t_start = time.perf_counter()
    os.makedirs(args.out_dir, exist_ok=True)
    cfg = ppo_config(env_name, args.num_timesteps, args.tiny, args.num_evals)
    episode_length = args.episode_length or (TINY_EPISODE_LENGTH if args.tiny else 1000)
    episodes = args.episodes if args.episodes is not None else (TINY_EPISODES if args.tiny else 50)
    log(f"[{env_name}] device {_device_str()}; PPO {json.dumps(cfg)}")

    # The PPO env is the raw brax env of the very BraxEnv that records the demos: identical dynamics.
    rec_env = BraxEnv(env_name, backend=args.backend, episode_length=episode_length)
    make_policy, params, info = train_ppo(rec_env.brax_env, cfg, args.max_train_minutes, log=log)
    params_path = os.path.join(args.out_dir, f"{env_name}_ppo_params.pkl")
    brax_model.save_params(params_path, params)

    rec = record_demos(env_name, rec_env, make_policy, params, episodes, args)
    extra = dict(
        params_file=os.path.abspath(params_path),
        ppo=dict(cfg, trained_steps=info["trained_steps"], stopped_early=info["stopped_early"],
                 max_train_minutes=args.max_train_minutes),
        eval_curve=info["eval_curve"],
        wall_s=dict(ppo=round(info["train_wall_s"], 1), record=round(rec["record_wall_s"], 1),
                    total=round(time.perf_counter() - t_start, 1)),
    )
    return write_meta(env_name, episodes, episode_length, args, rec, extra, log)


def record_demos(env_name: str, rec_env, make_policy, params, episodes: int, args) -> dict:
    """Records `episodes` expert (deterministic) and random episodes through rec_env (a BraxEnv), writes the
    demo npz (args.out or OUT_DIR/<env>.npz) and, unless args.no_html, an html of the first expert episode.
    Returns {expert_eps, random_eps, npz_path, backend, html_path (None if not written), record_wall_s}."""
    from envs.brax_envs import save_html

    t_rec = time.perf_counter()
    recorder = make_recorder(rec_env, make_policy, episodes)
    key_expert, key_random = jax.random.split(jax.random.PRNGKey(args.seed))
    expert_eps, xs = split_episodes(recorder(params, jnp.asarray(False), key_expert))
    random_eps, _ = split_episodes(recorder(params, jnp.asarray(True), key_random))
    record_wall_s = time.perf_counter() - t_rec
    npz_path = args.out if args.out else os.path.join(args.out_dir, f"{env_name}.npz")
    os.makedirs(os.path.dirname(os.path.abspath(npz_path)), exist_ok=True)
    save_demos(npz_path, env_name, expert_eps)
    html_path = os.path.join(args.out_dir, f"{env_name}_expert.html")
    html_ok = (not args.no_html) and save_html(html_path, rec_env, xs)
    return dict(expert_eps=expert_eps, random_eps=random_eps, npz_path=npz_path, backend=rec_env.backend,
                html_path=os.path.abspath(html_path) if html_ok else None, record_wall_s=record_wall_s)


def write_meta(env_name: str, episodes: int, episode_length: int, args, rec: dict, extra: dict, log=print) -> dict:
    """Writes OUT_DIR/<env>_meta.json: the keys every expert meta has (returns of the recorded expert and
    random episodes, files, device, versions) plus `extra` (trainer-specific); logs one summary line."""
    npz_path = rec["npz_path"]
    meta = dict(
        env=env_name, backend=rec["backend"],
        expert_return=returns_stats(rec["expert_eps"]), random_return=returns_stats(rec["random_eps"]),
        episodes=episodes, episode_length=episode_length,
        demo_file=os.path.abspath(npz_path), demo_file_bytes=os.path.getsize(npz_path), html_file=rec["html_path"],
        device=_device_str(), versions=_versions(), tiny=bool(args.tiny), seed=args.seed,
        **extra,
    )
    with open(os.path.join(args.out_dir, f"{env_name}_meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    er, rr = meta["expert_return"], meta["random_return"]
    log(f"[{env_name}] MJX-recorded expert return {er['mean']:.1f} +- {er['std']:.1f} (len {er['mean_length']:.0f}, "
        f"{er['terminated']} terminated); random {rr['mean']:.1f} +- {rr['std']:.1f}; "
        f"demos {npz_path} ({meta['demo_file_bytes'] / 1e6:.2f} MB); wall {meta['wall_s']}")
    return meta


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", nargs="+", default=["halfcheetah"], choices=sorted(PPO_CONFIGS),
                   help="one or more envs, trained one after the other")
    p.add_argument("--num-timesteps", type=int, default=None,
                   help="PPO env steps (default per env: " + ", ".join(
                       f"{k} {v['num_timesteps']:,}" for k, v in PPO_CONFIGS.items()) + ")")
    p.add_argument("--num-evals", type=int, default=None,
                   help="PPO evals incl. the one at step 0 (default 6). Each is a 1000-step rollout of 128 envs,"
                        " as long as ~6 (halfcheetah) / ~12 (ant) PPO training steps of env stepping")
    p.add_argument("--max-train-minutes", type=float, default=3.0,
                   help="wall-clock guard on PPO (incl. compile): stop at the next eval past it; <= 0: none")
    p.add_argument("--episodes", type=int, default=None, help="demonstration episodes (default 50; tiny 2)")
    p.add_argument("--episode-length", type=int, default=None, help="steps per episode (default 1000; tiny 20)")
    p.add_argument("--out-dir", default=str(EXPERTS_DIR))
    p.add_argument("--out", default=None, help="demo .npz path (single --env only; default OUT_DIR/<env>.npz)")
    p.add_argument("--backend", default="mjx", choices=["mjx", "generalized", "positional", "spring"])
    p.add_argument("--seed", type=int, default=0, help="seed of the recording rollouts (PPO uses brax's seed)")
    p.add_argument("--no-html", action="store_true", help="skip the html rendering of an expert episode")
    p.add_argument("--tiny", action="store_true", help="CPU smoke test: a few thousand PPO steps, 2 short episodes")
    args = p.parse_args(argv)
    if args.out and len(args.env) > 1:
        p.error("--out needs a single --env")
    if args.max_train_minutes is not None and args.max_train_minutes <= 0:
        args.max_train_minutes = None
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    warnings.filterwarnings("ignore", message=".*not actively being maintained.*")
    metas = [run_one(name, args, log=lambda s: print(s, flush=True)) for name in args.env]
    print(json.dumps({m["env"]: dict(expert=m["expert_return"]["mean"], random=m["random_return"]["mean"],
                                     wall_s=m["wall_s"]["total"]) for m in metas}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
