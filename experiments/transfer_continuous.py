"""Reward transfer on continuous control (issue 14 item 3, the continuous part): learn a state-only reward on
HalfCheetah, freeze it, train a fresh PPO policy on CHANGED dynamics (`halfcheetah_heavy`: the torso twice as
heavy), score it by the TRUE reward of the changed env.

    python -m experiments.transfer_continuous --sources mairl_s=RUN_DIR airl_s airl_sa=RUN_DIR gail=RUN_DIR
    python -m experiments.transfer_continuous --sources airl_s --resume     # add / redo one source in --out
    python -m experiments.transfer_continuous --references-only             # the true-reward PPO reference(s)

Sources: NAME (trained here on the source env into --root/source-NAME-s{seed}, the cpu preset with a
--source-minutes budget, unless that run dir already has a summary) or NAME=RUN_DIR (an existing run). NAME is
mairl_s (MAIRL(s)), airl_s (`--algo airl --reward-input s`), airl_sa (AIRL(s,a)) or gail (GAIL: no reward to
transfer; its discriminator's generator reward stands in).

Learner (the same for every reward): the project's PPO (baselines/ppo.py) with AIRL's continuous generator settings
(dispatch.config_for('airl', env, 'cpu'): 16 envs x 50 steps per iteration, 4 epochs x 4 minibatches, lr 1e-3,
gamma 0.99) on r(s, a, s') - alpha log pi, r the frozen `mairl_jax.reuse.reward.load` reward (g of the moving-average
D; GAIL: D's reward), alpha the source run's entropy weight; the policy starts at the expert's action marginal
(the shipped demos' normaliser, identical for every learner), --ppo-iterations iterations each.
References on the changed env: an EXPERT of the changed env trained by the shipped expert's own recipe
(experiments/train_expert_cpu.py's PPO with the settings of mairl_jax/data/experts/<env>_meta.json, --expert-minutes
budget), PPO with the learners' settings and budget on the TRUE reward (one per --ref-alphas: what this learner
reaches with the true reward), random actions, and what not re-training gives: each source's own policy and
--expert-clone (a BC clone of the shipped expert, whose parameters were not shipped) run unchanged on the changed env.
Score: true return of the mean-action and the stochastic policy over --eval-episodes episodes; normalized =
(R - R_random) / (R_expert - R_random), R_expert the best mean-action return of a true-reward policy on the
changed env (the recipe expert or a PPO reference, whichever is higher: an honest upper bound);
`normalized_vs_ppo_true` uses the best same-learner true-reward PPO reference instead, and
`normalized_vs_shipped` the shipped expert's return on the ORIGINAL dynamics.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mairl_jax.run import evaluate
from mairl_jax.reuse import reward
from mairl_jax.config import Config
from experiments.provenance import device, git_commit

SOURCES = {"mairl_s": ("mairl", "s"), "airl_s": ("airl", "s"), "airl_sa": ("airl", "s,a"), "gail": ("gail", "s,a")}
LABELS = {"mairl_s": "MAIRL(s)", "airl_s": "AIRL(s)", "airl_sa": "AIRL(s,a)", "gail": "GAIL (its D)"}
CHUNK = 20  # PPO iterations per jitted chunk (one learning-curve point each)


# --- sources ----------------------------------------------------------------------------------------------------
def parse_source(spec: str) -> tuple[str, str, str | None]:
    """'NAME[:TAG][=RUN_DIR]' -> (row key NAME or NAME:TAG, NAME, run_dir or None). A TAG tells two runs of one
    source apart (e.g. mairl_s:old=DIR and mairl_s)."""
    key, _, run_dir = spec.partition("=")
    name = key.partition(":")[0]
    if name not in SOURCES:
        raise SystemExit(f"error: unknown source '{name}'; choose from {', '.join(SOURCES)}")
    return key, name, run_dir or None


def label(key: str) -> str:
    """Display name of a row key 'NAME[:TAG][@alphaA][@pathwise]'."""
    key, pathwise = (key[:-len("@pathwise")], True) if key.endswith("@pathwise") else (key, False)
    rest, _, alpha = key.partition("@alpha")
    name, _, tag = rest.partition(":")
    return (LABELS[name] + (f" [{tag}]" if tag else "") + (f" alpha {alpha}" if alpha else "")
            + (", pathwise learner" if pathwise else ""))


def source_config(name: str, env: str, preset: str, seed: int, run_dir: str, minutes: float,
                  iterations: int | None) -> Config:
    """The Config of a source trained here: the project's preset of that algorithm, a wall-clock budget."""
    from mairl_jax.baselines import dispatch
    from mairl_jax.config import preset_config

    algo, reward_input = SOURCES[name]
    top = dict(reward_input=reward_input, seed=seed, run_dir=run_dir)
    cfg = preset_config(env, preset, **top) if algo == "mairl" else dispatch.config_for(algo, env, preset, **top)
    its = cfg.train.iterations if iterations is None else iterations  # the preset's unless given
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, max_minutes=minutes, iterations=its))


def ensure_source(name: str, run_dir: str | None, args, seed: int) -> str:
    """The source's run dir; trains it (runner / dispatch) unless it has a summary.json or was given."""
    if run_dir is not None:
        return run_dir
    run_dir = str(Path(args.root) / f"source-{name}-s{seed}")
    if not (Path(run_dir) / "summary.json").exists():
        from mairl_jax.run import runner
        from mairl_jax.baselines import dispatch

        cfg = source_config(name, args.source_env, args.preset, seed, run_dir, args.source_minutes,
                            args.source_iterations)
        runner.run(cfg) if cfg.algo == "mairl" else dispatch.runner_for(cfg.algo)(cfg)
    return run_dir


def source_summary(run_dir: str) -> dict:
    """What the source reached on its own env (its summary.json; {} for a run stopped without one)."""
    p = Path(run_dir) / "summary.json"
    s = json.loads(p.read_text()) if p.exists() else {}
    keys = ("algo", "reward_input", "iterations", "env_steps", "wall_s", "normalized_return",
            "normalized_return_mean_action", "return_mean", "return_mean_action")
    return {k: s[k] for k in keys if k in s}


# --- the learner ----------------------------------------------------------------------------------------------
def learner_config(env_name: str, preset: str, seed: int) -> Config:
    """The learner's settings: AIRL's PPO generator of the preset (the same for every reward and the reference)."""
    from mairl_jax.baselines import dispatch

    return dispatch.config_for("airl", env_name, preset, reward_input="s", seed=seed)


def expert_norm(env_name: str, preset: str, env):
    """The normaliser of the shipped demonstrations of env_name (what every source run fitted too); env: any env
    with env_name's spec (the changed env: the same shapes)."""
    from mairl_jax import data
    from mairl_jax.nets import normalizer
    from mairl_jax.config import preset_config
    from mairl_jax.run.inputs import expert_demos

    expert = data.to_transitions(expert_demos(preset_config(env_name, preset), env))
    return normalizer.fit(expert.obs, expert.act, expert.next_obs, enabled=True)


def make_ppo(cfg: Config, env):
    from mairl_jax.baselines.adversarial_ppo import PPO_SETTINGS
    from mairl_jax.baselines.ppo import Ppo, ppo_config
    from mairl_jax.nets.policy import Policy

    policy = Policy.for_env(cfg.policy, env)
    return Ppo(ppo_config(cfg, **PPO_SETTINGS.get(("airl", "continuous"), {})), policy, env)


def reward_of(r: reward.LearnedReward | None, alpha: float):
    """rollout [T, N] -> PPO reward [T, N]: r(s, a, s', term) - alpha log pi, or the TRUE reward when r is None."""
    def fn(rollout):
        base = rollout.reward if r is None else r(rollout.obs, rollout.act, rollout.next_obs, rollout.term)
        return base - alpha * rollout.logp
    return fn


def make_chunk(ppo, reward_fn, iters: int):
    """jit(scan) of `iters` PPO iterations on reward_fn: state -> (state, per-iteration mean TRUE reward [iters])."""
    def one(state, _):
        state, rollout = ppo.collect(state)
        state, _ = ppo.update(state, rollout, reward_fn(rollout))
        return state, jnp.mean(rollout.reward)
    return jax.jit(lambda s: jax.lax.scan(one, s, None, length=iters))


def train_ppo(ppo, reward_fn, norm, iterations: int, seed: int, max_minutes: float):
    """(PpoState, curve): PPO for `iterations` (CHUNK-rounded) or until max_minutes; curve rows per chunk:
    iteration, env_steps, true_return_est (mean per-step true reward x 1000: the learning curve, not a score)."""
    state = jax.jit(ppo.init)(jax.random.PRNGKey(seed), norm)
    chunk = make_chunk(ppo, reward_fn, CHUNK)
    t0, curve = time.time(), []
    for _ in range(max(1, iterations // CHUNK)):
        state, true_r = chunk(state)
        curve.append({"iteration": int(state.iteration), "env_steps": int(state.env_steps),
                      "true_return_est": round(float(jnp.mean(true_r)) * 1000, 1),
                      "wall_s": round(time.time() - t0, 1)})
        if time.time() - t0 > 60 * max_minutes:
            break
    return state, curve


def train_pathwise(run, env, args, seed: int):
    """(Mairl, TrainState, curve): MAIRL's pathwise learner (trainer.Mairl) on env with D frozen at the source
    run's EMA parameters (D's learning rate 0) and the source's normaliser, so its reward is exactly the loaded
    one; policy and F start fresh; the target env's preset otherwise, the source's D / F / policy sizes and alpha.
    Stops after --ppo-iterations or --ppo-minutes."""
    from mairl_jax import data
    from mairl_jax.config import preset_config
    from mairl_jax.run.inputs import expert_demos
    from mairl_jax.core.trainer import Mairl

    src = run.cfg
    base = preset_config(args.target_env, args.preset, algo="mairl", reward_input=src.reward_input, seed=seed)
    cfg = dataclasses.replace(base, disc=dataclasses.replace(src.disc, lr=0.0), dynamics=src.dynamics,
                              policy=src.policy, train=dataclasses.replace(
                                  base.train, entropy_weight=src.train.entropy_weight, iterations=args.ppo_iterations))
    algo = Mairl(cfg, env)
    expert = data.to_transitions(expert_demos(preset_config(args.source_env, args.preset), env))
    state = jax.jit(algo.init)(jax.random.PRNGKey(seed), expert)
    frozen = run.state.disc_ema
    state = state.replace(disc_params=frozen, disc_ema=frozen, norm=run.norm)
    chunk, t0, curve = algo.make_chunk(), time.time(), []
    while int(state.iteration) < args.ppo_iterations and time.time() - t0 < 60 * args.ppo_minutes:
        state, metrics = chunk(state, expert)
        curve.append({"iteration": int(state.iteration), "env_steps": int(state.env_steps),
                      "true_return_est": round(float(jnp.mean(metrics["true_reward"])) * 1000, 1),
                      "wall_s": round(time.time() - t0, 1)})
    return algo, state, curve


# --- scoring ----------------------------------------------------------------------------------------------------
def policy_scores(env, policy, params, norm, key, episodes: int) -> dict:
    """{return_mean_action, return_stochastic} of a policy network on env (evaluate's cached programs: every
    learner and source of one policy architecture shares them)."""
    return {f"return_{tag}": float(jnp.mean(evaluate.policy_returns(env, policy, params, norm, key, episodes, det)))
            for tag, det in (("mean_action", True), ("stochastic", False))}


def loaded_policy_scores(env, run_dir: str, key, episodes: int) -> dict:
    """A saved run's policy (mairl_jax.reuse.actor) run unchanged on env: what not re-training gives."""
    from mairl_jax.reuse import actor

    pi = actor.load(run_dir)
    return policy_scores(env, pi.policy, pi.params, pi.norm, key, episodes)


def normalize(row: dict, refs: dict) -> dict:
    """row with, for each of its return_{mean_action, stochastic}: normalized_* (1 = refs['expert'], the best
    mean-action return of a true-reward policy on the changed env: train_changed_expert's or a PPO reference's),
    normalized_vs_ppo_true_* (1 = the best same-learner true-reward PPO reference) and normalized_vs_shipped_*
    (1 = the shipped expert's return on the ORIGINAL dynamics); 0 = random actions on the changed env."""
    lo = refs["random"]
    tops = {"normalized": refs["expert"], "normalized_vs_ppo_true": refs["reference_best"],
            "normalized_vs_shipped": refs["shipped_expert_original_env"]}
    out = dict(row)
    for tag in ("mean_action", "stochastic"):
        if f"return_{tag}" in row:
            for name, hi in tops.items():
                out[f"{name}_{tag}"] = (row[f"return_{tag}"] - lo) / (hi - lo)
    return out


def rewards_along(env, r: reward.LearnedReward, act_fn, key, envs: int) -> tuple[np.ndarray, np.ndarray]:
    """(learned [L, envs], true [L, envs]) rewards of one episode (L = episode_length) of `envs` envs of env
    under act_fn(obs [E, do], key) -> [E, da]."""
    def run(key):
        k_reset, k_act = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, envs))

        def step(states, k):
            act = act_fn(states.obs, k)
            nxt, out = jax.vmap(env.step)(states, act)
            return nxt, (r(states.obs, act, out.next_obs, out.term), out.reward)
        return jax.lax.scan(step, states, jax.random.split(k_act, env.spec.episode_length))[1]
    learned, true = jax.jit(run)(key)
    return np.asarray(learned), np.asarray(true)


def reward_diagnostics(env, r: reward.LearnedReward, act_fns: dict, key, envs: int = 8) -> dict:
    """Does the frozen reward rank behaviour on the changed env as the true reward does? Per policy of act_fns
    ({name: act_fn}): mean per-step learned and true reward; 'pearson': of learned vs true per-step rewards over
    all their transitions pooled. A learner whose policy gets MORE learned reward than the source's policy but less
    true reward has found where the frozen reward is wrong."""
    out, pooled = {}, []
    for name, fn in act_fns.items():
        learned, true = rewards_along(env, r, fn, key, envs)
        out[name] = {"learned_reward_per_step": float(learned.mean()), "true_reward_per_step": float(true.mean())}
        pooled.append((learned.ravel(), true.ravel()))
    lr, tr = (np.concatenate(x) for x in zip(*pooled))
    out["pearson"] = float(np.corrcoef(lr, tr)[0, 1])
    return out


def run_reference(args, env, norm, alpha: float, key) -> dict:
    """PPO with the learners' settings and budget on the TRUE reward of the changed env (entropy weight alpha)."""
    t0 = time.time()
    ppo = make_ppo(learner_config(args.source_env, args.preset, args.seed), env)
    state, curve = train_ppo(ppo, reward_of(None, alpha), norm, args.ppo_iterations, args.seed, args.ppo_minutes)
    scores = policy_scores(env, ppo.policy, state.policy_params, state.norm, key, args.eval_episodes)
    return {**scores, "alpha": alpha, "iterations": int(state.iteration), "env_steps": int(state.env_steps),
            "wall_s": round(time.time() - t0, 1), "curve": curve}


def run_transfer(run_dir: str, args, env, norm, key) -> dict:
    """One source: its frozen reward trains a fresh PPO policy on env; scores by the true reward. The entropy
    weight alpha is the source run's unless --learner-alpha."""
    from mairl_jax.reuse.saved_run import open_run

    t0 = time.time()
    run = open_run(run_dir)
    r = reward.from_run(run)
    alpha = run.cfg.train.entropy_weight if args.learner_alpha is None else args.learner_alpha
    if args.learner == "pathwise":
        learner, state, curve = train_pathwise(run, env, args, args.seed)
    else:
        learner = make_ppo(learner_config(args.source_env, args.preset, args.seed), env)
        state, curve = train_ppo(learner, reward_of(r, alpha), norm, args.ppo_iterations, args.seed, args.ppo_minutes)
    scores = policy_scores(env, learner.policy, state.policy_params, state.norm, key, args.eval_episodes)
    from mairl_jax.reuse import actor

    src_pi = actor.from_run(run)
    diag = None if args.diag_envs <= 0 else reward_diagnostics(env, r, {
        "learner": evaluate.policy_act_fn(learner.policy, state.policy_params, state.norm, False),
        "source_policy": lambda o, k: src_pi.act(o, k),
        "random": evaluate.random_act_fn(env.spec)}, key, args.diag_envs)
    stay = policy_scores(env, src_pi.policy, src_pi.params, src_pi.norm, key, args.eval_episodes)
    return {"source_dir": run_dir, "source": source_summary(run_dir), "reward_state_only": r.state_only,
            "alpha": alpha, "learner": args.learner, "no_retraining": stay, "reward_diagnostics": diag,
            "ppo": {**scores, "iterations": int(state.iteration), "env_steps": int(state.env_steps),
                    "wall_s": round(time.time() - t0, 1), "curve": curve}}


def train_changed_expert(source_env: str, target_env: str, minutes: float, episodes: int, seed: int) -> dict:
    """An expert of the CHANGED env made by the shipped expert's own recipe: experiments/train_expert_cpu.py's PPO
    with the PPO settings recorded in the shipped <source_env>_meta.json (1.2M env steps for halfcheetah), on the
    target env's native engine; its deterministic and stochastic returns over `episodes` native episodes."""
    from experiments import train_expert_cpu as tec
    from mairl_jax.run.inputs import EXPERTS_DIR

    rec = json.loads((EXPERTS_DIR / f"{source_env}_meta.json").read_text())["ppo"]
    fields = {f.name for f in dataclasses.fields(tec.PPOConfig)}
    cfg = tec.PPOConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in rec.items() if k in fields})
    t0 = time.time()
    params, obs_rms, info = tec.train_ppo(target_env, cfg, minutes, log=lambda *a: None)
    pp = tec.policy_params(params, obs_rms)
    rets = {det: tec.evaluate_native(target_env, pp, episodes, cfg.episode_length, seed, det) for det in (True, False)}
    return {"return_mean_action": float(np.mean(rets[True])), "return_stochastic": float(np.mean(rets[False])),
            "return_mean_action_std": float(np.std(rets[True])), "trained_steps": info["trained_steps"],
            "stopped_early": info["stopped_early"], "recipe": f"mairl_jax/data/experts/{source_env}_meta.json ppo",
            "wall_s": round(time.time() - t0, 1)}


# --- the record -------------------------------------------------------------------------------------------------
def shipped_expert(env_name: str) -> dict:
    """The shipped expert's and random returns on the ORIGINAL env (mairl_jax/data/experts/<env>_meta.json)."""
    from mairl_jax.run.inputs import EXPERTS_DIR

    m = json.loads((EXPERTS_DIR / f"{env_name}_meta.json").read_text())
    return {"expert": m["expert_return"]["mean"], "random": m["random_return"]["mean"]}


def references(args, env, norm, key, old: dict) -> dict:
    """Reference returns on the changed env (old: a previous record's references, reused with --resume)."""
    refs = dict(old)
    refs["shipped_expert_original_env"] = shipped_expert(args.source_env)["expert"]
    if "random" not in refs:
        refs["random"] = float(jnp.mean(evaluate.random_returns(env, key, args.eval_episodes)))
    if args.expert_clone and "expert_clone" not in refs:
        refs["expert_clone"] = {"run_dir": args.expert_clone,
                                **loaded_policy_scores(env, args.expert_clone, key, args.eval_episodes)}
    if args.expert_minutes > 0 and "changed_expert" not in refs:
        refs["changed_expert"] = train_changed_expert(args.source_env, args.target_env, args.expert_minutes,
                                                      args.eval_episodes, args.seed)
        print(f"expert of the changed env (the shipped expert's recipe): mean action "
              f"{refs['changed_expert']['return_mean_action']:.1f}", flush=True)
    ppo_refs = refs.setdefault("ppo_true_reward", {})
    for alpha in args.ref_alphas:
        if str(alpha) not in ppo_refs:
            ppo_refs[str(alpha)] = run_reference(args, env, norm, alpha, key)
            print(f"reference PPO on the true reward (alpha {alpha}): mean action "
                  f"{ppo_refs[str(alpha)]['return_mean_action']:.1f}", flush=True)
    if not ppo_refs:
        raise SystemExit("error: no true-reward reference: pass --ref-alphas")
    refs["reference_best"] = max(v["return_mean_action"] for v in ppo_refs.values())
    # The normaliser's 1: the best true-reward policy trained on the changed env, by either recipe (the shipped
    # expert's recipe need not beat the learners' PPO on the true reward).
    recipe = refs.get("changed_expert", {}).get("return_mean_action", -np.inf)
    refs["expert"] = max(recipe, refs["reference_best"])
    refs["expert_from"] = "changed_expert" if recipe >= refs["reference_best"] else "ppo_true_reward"
    return refs


def summary(refs: dict, rows: dict) -> dict:
    """{source: normalized mean-action / stochastic returns, re-trained and not}."""
    out = {}
    for name, row in rows.items():
        ppo, stay = normalize(row["ppo"], refs), normalize(row["no_retraining"], refs)
        out[name] = {"label": label(name), **{k: ppo[k] for k in ppo if k.startswith("normalized")},
                     "no_retraining_normalized_mean_action": stay["normalized_mean_action"]}
    return out


def markdown(record: dict) -> str:
    """docs/results/transfer_continuous.md: the references and one row per source, from the record alone."""
    refs = record["references"]
    f = lambda x: "-" if x is None else f"{x:.3f}"
    lines = [f"# Reward transfer, continuous: {record['source_env']} -> {record['target_env']} "
             f"(mass_scale {record['mass_scale']})", "",
             f"Commands: {'; '.join(f'`{c}`' for c in record['command'])}", "",
             f"Commits: {', '.join(record['commit'])}; device: {record['device']}; backend {record['backend']}; "
             f"seed {record['seed']}; wall s per command: {record['wall_s']}", "",
             "References on the changed env (true return):", ""]
    if "changed_expert" in refs:
        e = refs["changed_expert"]
        lines.append(f"- expert of the changed env (the shipped expert's recipe, {e['trained_steps']} env steps, "
                     f"{e['wall_s']} s): mean action {e['return_mean_action']:.1f}, stochastic "
                     f"{e['return_stochastic']:.1f}")
    for alpha, r in refs["ppo_true_reward"].items():
        lines.append(f"- PPO on the true reward, the learners' settings and budget, alpha {alpha} ({r['env_steps']} "
                     f"env steps, {r['wall_s']} s): mean action {r['return_mean_action']:.1f}, stochastic "
                     f"{r['return_stochastic']:.1f}")
    lines.append(f"- random actions: {refs['random']:.1f}; the shipped expert on the ORIGINAL env: "
                 f"{refs['shipped_expert_original_env']:.1f}")
    if "expert_clone" in refs:
        c = refs["expert_clone"]
        lines.append(f"- not re-trained: {c['run_dir']} (BC clone of the shipped expert) on the changed env: "
                     f"mean action {c['return_mean_action']:.1f}, stochastic {c['return_stochastic']:.1f}")
    lines += ["", f"Normalized = (R - R_random) / (R_expert - R_random) on the changed env; R_expert = "
              f"{refs['expert']:.1f} ({refs['expert_from']}: the best true-reward policy trained there).", "",
              "| reward from | source on its own env (mean action) | its policy, not re-trained | PPO on the frozen "
              "reward: mean action / stochastic | same, vs true-reward PPO (best alpha) | PPO env steps, wall s |",
              "|---|---|---|---|---|---|"]
    for key, s in record["summary"].items():
        row = record["runs"][key]
        lines.append(f"| {s['label']} | {f(row['source'].get('normalized_return_mean_action'))} | "
                     f"{f(s['no_retraining_normalized_mean_action'])} | {f(s['normalized_mean_action'])} / "
                     f"{f(s['normalized_stochastic'])} | {f(s['normalized_vs_ppo_true_mean_action'])} / "
                     f"{f(s['normalized_vs_ppo_true_stochastic'])} | {row['ppo']['env_steps']}, "
                     f"{row['ppo']['wall_s']} |")
    diag = {k: row["reward_diagnostics"] for k, row in record["runs"].items() if row.get("reward_diagnostics")}
    if diag:
        lines += ["", "Reward diagnostics on the changed env (reward_diagnostics: one episode of 8 envs per policy; "
                  "per-step means, learned / true):", "",
                  "| reward from | Pearson(learned, true) | PPO learner | source policy | random actions |",
                  "|---|---|---|---|---|"]
        cell = lambda d: f"{d['learned_reward_per_step']:.3f} / {d['true_reward_per_step']:.3f}"
        for k, d in diag.items():
            lines.append(f"| {label(k)} | {d['pearson']:.3f} | {cell(d['learner'])} | {cell(d['source_policy'])} | "
                         f"{cell(d['random'])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sources", nargs="*", default=list(SOURCES), help="NAME[:TAG][=RUN_DIR]")
    ap.add_argument("--source-env", default="halfcheetah")
    ap.add_argument("--target-env", default="halfcheetah_heavy", help="registered changed-dynamics env")
    ap.add_argument("--preset", default="cpu", choices=("cpu", "tiny", "paper"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--source-minutes", type=float, default=8.0, help="budget of a source trained here")
    ap.add_argument("--source-iterations", type=int, default=None, help="default: the preset's")
    ap.add_argument("--ppo-iterations", type=int, default=2000)
    ap.add_argument("--ppo-minutes", type=float, default=10.0, help="wall-clock cap of each PPO learner")
    ap.add_argument("--ref-alphas", type=float, nargs="*", default=[1.0], help="true-reward PPO references")
    ap.add_argument("--expert-minutes", type=float, default=8.0,
                    help="budget of the changed env's expert (train_changed_expert); 0: none")
    ap.add_argument("--expert-clone", default=None, help="run dir of a clone of the shipped expert (e.g. BC)")
    ap.add_argument("--learner-alpha", type=float, default=None,
                    help="entropy weight of every transfer learner (default: its source run's); rows get @alphaA")
    ap.add_argument("--learner", choices=("ppo", "pathwise"), default="ppo",
                    help="the re-trained learner: our PPO, or MAIRL's pathwise learner with D frozen (MAIRL sources; "
                         "rows get @pathwise; its scores are stored under the row's 'ppo' key like PPO's)")
    ap.add_argument("--diag-envs", type=int, default=8, help="episodes per policy of reward_diagnostics (0: none)")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--backend", default="native", help="physics of the changed env (native | mjx)")
    ap.add_argument("--root", default="runs/transfer_continuous", help="source run dirs trained here")
    ap.add_argument("--out", default="docs/results/transfer_continuous.json")
    ap.add_argument("--figure", default=None, help="PNG (default: --out with .png)")
    ap.add_argument("--resume", action="store_true", help="keep the references and other sources of --out")
    ap.add_argument("--references-only", action="store_true")
    args = ap.parse_args(argv)
    from envs import registry

    t0 = time.time()
    out = Path(args.out)
    old = json.loads(out.read_text()) if args.resume and out.exists() else {}
    env = registry.make(args.target_env, backend=args.backend)
    norm = expert_norm(args.source_env, args.preset, env)
    key = jax.random.PRNGKey(10_000 + args.seed)
    refs = references(args, env, norm, key, old.get("references", {}))
    rows = dict(old.get("runs", {}))
    out.parent.mkdir(parents=True, exist_ok=True)

    def write() -> dict:
        cmd = "python -m experiments.transfer_continuous " + " ".join(sys.argv[1:] if argv is None else argv)
        record = {"command": old.get("command", []) + [cmd], "commit": old.get("commit", []) + [git_commit(True)],
                  "device": device(), "source_env": args.source_env, "target_env": args.target_env,
                  "mass_scale": _mass_scale(args.target_env), "backend": args.backend, "preset": args.preset,
                  "seed": args.seed, "references": refs, "summary": summary(refs, rows), "runs": rows,
                  "wall_s": old.get("wall_s", []) + [round(time.time() - t0, 1)]}
        out.write_text(json.dumps(record, indent=1) + "\n")
        out.with_suffix(".md").write_text(markdown(record))
        return record

    record = write()
    for spec in ([] if args.references_only else args.sources):
        name, base, run_dir = parse_source(spec)
        if args.learner_alpha is not None:
            name = f"{name}@alpha{args.learner_alpha}"
        if args.learner == "pathwise":
            name = f"{name}@pathwise"
        run_dir = ensure_source(base, run_dir, args, args.seed)
        rows[name] = run_transfer(run_dir, args, env, norm, key)
        s = summary(refs, {name: rows[name]})[name]
        print(f"{label(name)}: normalized {s['normalized_mean_action']:.3f} (mean action) "
              f"{s['normalized_stochastic']:.3f} (stochastic); not re-trained "
              f"{s['no_retraining_normalized_mean_action']:.3f}", flush=True)
        record = write()
    plot(record, Path(args.figure) if args.figure else out.with_suffix(".png"))
    print(f"wrote {out}", flush=True)
    return record


def _mass_scale(target: str):
    from envs.brax_envs import VARIANTS

    return VARIANTS.get(target, (None, None))[1]


def plot(record: dict, path: Path) -> None:
    """Left: true-return learning curves of every learner on the changed env; right: normalized final returns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(15, 5.5), gridspec_kw={"width_ratios": [1.1, 1]})
    for (alpha, ref), style in zip(record["references"]["ppo_true_reward"].items(), ("k--", "k:", "k-.")):
        c = ref["curve"]
        a.plot([p["env_steps"] for p in c], [p["true_return_est"] for p in c], style,
               label=f"true reward, alpha {alpha}")
    colors = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(record["runs"]), 1)))
    for (name, row), col in zip(record["runs"].items(), colors):
        c = row["ppo"]["curve"]
        a.plot([p["env_steps"] for p in c], [p["true_return_est"] for p in c], color=col, lw=1, label=label(name))
    a.set(xlabel="env steps on the changed env", ylabel="true return (per-step mean x 1000)",
          title=f"PPO on frozen rewards: {record['target_env']}")
    a.legend(fontsize=7, ncol=2, loc="upper left")
    names = list(record["summary"])
    y = np.arange(len(names))
    for i, (tag, lab) in enumerate((("normalized_mean_action", "re-trained, mean action"),
                                    ("normalized_stochastic", "re-trained, stochastic"),
                                    ("no_retraining_normalized_mean_action", "source policy, not re-trained"))):
        b.barh(y + (i - 1) * 0.27, [record["summary"][n][tag] for n in names], 0.27, label=lab)
    b.axvline(0.8, color="gray", ls=":", lw=1)  # the goal
    b.set_yticks(y, [label(n) for n in names], fontsize=8)
    b.invert_yaxis()
    b.set(xlabel="normalized (1 = best true-reward policy on the changed env)", title="score on the changed dynamics")
    b.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
