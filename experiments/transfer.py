"""Reward transfer (issue 14 item 3): learn a reward on one dynamics, freeze it, train a fresh policy on changed
dynamics, score it by the TRUE reward there.

    python -m experiments.transfer                          # GridWorld, S-shaped maze of inner walls; 1 seed
    python -m experiments.transfer --seeds 0 1 2 --blocked 3 8 9 --out /tmp/transfer_l.json   # another wall
    python -m experiments.transfer --sources gail --out /tmp/g.json; python -m experiments.transfer \
        --merge /tmp/a.json /tmp/g.json --out docs/results/transfer.json     # sources as parallel processes

Sources (trained on the original GridWorld through the project's runners, run dirs under --root, reused when
their summary.json exists): MAIRL(s), AIRL(s), AIRL(s,a) and GAIL (which has no reward to transfer: its
discriminator reward, softplus(l) or the logit, stands in). Each frozen reward (`mairl_jax.reuse.reward`: g of the
moving-average discriminator; GAIL's D) trains two fresh learners on the changed GridWorld (`--blocked` cells are
inner walls; start cells exclude them):
- ppo: baselines.ppo.Ppo on r(s, a, s') - alpha log pi (alpha = the source run's entropy weight);
- pathwise: MAIRL's trainer (trainer.Mairl, MGAIL's for GAIL) with D frozen at the loaded parameters (its learning
  rate 0: the discriminator steps are exact no-ops) and F learned afresh on the changed dynamics; its policy
  objective is f - alpha log pi, f = g + gamma h(s') - h(s), a potential-based shaping of g (same optimum).
Score: normalized return (R - R_random) / (R_expert - R_random) of the mean-action (argmax) and the stochastic
policy over --eval-episodes episodes on the changed env; the expert is the soft-value-iteration expert of the
true reward under the CHANGED dynamics (temperature 1, as the demonstrations' expert). `source_expert` is the
original expert's policy run unchanged on the changed env (what not re-training gives).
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

from envs import gridworld as gw
from mairl_jax.run import evaluate
from mairl_jax.reuse import reward
from mairl_jax.config import Config, preset_config
from experiments.provenance import git_commit

SOURCES = {"mairl_s": ("mairl", "s"), "airl_s": ("airl", "s"), "airl_sa": ("airl", "s,a"), "gail": ("gail", "s,a")}
LEARNERS = ("ppo", "pathwise")
DEFAULT_BLOCKED = (6, 7, 8, 9, 15, 16, 17, 18)  # rows 1 and 3 walled but for one gap each: an S-shaped maze


def source_config(name: str, preset: str, seed: int, root: Path) -> Config:
    """The Config of a source run (the project's GridWorld presets of that algorithm)."""
    from mairl_jax.baselines import dispatch

    algo, reward_input = SOURCES[name]
    run_dir = str(root / f"source-{name}-s{seed}")
    if algo == "mairl":
        return preset_config("gridworld", preset, reward_input=reward_input, seed=seed, run_dir=run_dir)
    return dispatch.config_for(algo, "gridworld", preset, reward_input=reward_input, seed=seed, run_dir=run_dir)


def train_source(cfg: Config, partial: bool = False) -> dict:
    """The source run's summary (trains it unless its summary.json exists). partial: a run stopped before the end
    (checkpoints, no summary) is used as it is; its newest metrics.jsonl row stands in for the summary."""
    from mairl_jax.run import runner
    from mairl_jax.baselines import dispatch

    run_dir = Path(cfg.run_dir)
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    if partial and (run_dir / "metrics.jsonl").exists():
        last = json.loads((run_dir / "metrics.jsonl").read_text().strip().splitlines()[-1])
        return {"partial_source_iteration": last["iteration"], "reward_pearson": last.get("reward_pearson"),
                "return_mean": last["return_mean"]}
    return runner.run(cfg) if cfg.algo == "mairl" else dispatch.runner_for(cfg.algo)(cfg)


# --- the learners on the changed env --------------------------------------------------------------------------
def run_chunks(chunk, state, iterations: int, per_chunk: int):
    for _ in range(iterations // per_chunk):
        state, _ = chunk(state)
    return state


def learn_ppo(src: Config, r: reward.LearnedReward, env, iterations: int, seed: int):
    """(Policy, PpoState) of PPO trained on the frozen reward r on env."""
    from mairl_jax.baselines.adversarial_ppo import PPO_SETTINGS
    from mairl_jax.baselines.ppo import Ppo, ppo_config
    from mairl_jax.nets.normalizer import fit
    from mairl_jax.nets.policy import Policy

    alpha = src.train.entropy_weight
    policy = Policy(src.policy, env.spec.act_dim, env.spec.discrete)
    settings = PPO_SETTINGS.get(("airl", "gridworld"), {})  # entropy in the reward (alpha), as AIRL's generator
    ppo = Ppo(ppo_config(src, **settings), policy, env)
    reward_fn = lambda o, a, o2, term, logp: r(o, a, o2, term) - alpha * logp
    zero = jnp.zeros((1, env.spec.obs_dim))
    norm = fit(zero, jnp.zeros((1, env.spec.act_dim)), zero, enabled=False)  # one-hot inputs: identity
    state = jax.jit(ppo.init)(jax.random.PRNGKey(seed), norm)
    return policy, run_chunks(ppo.make_chunk(10, reward_fn), state, iterations, 10)


def pathwise_config(src: Config, iterations: int, seed: int) -> Config:
    """MAIRL's GridWorld preset with the source's D (architecture, GAIL reward form), its learning rate 0, and the
    source's entropy weight."""
    base = preset_config("gridworld", src.preset, reward_input=src.reward_input, seed=seed)
    return dataclasses.replace(base, disc=dataclasses.replace(src.disc, lr=0.0),
                               train=dataclasses.replace(base.train, entropy_weight=src.train.entropy_weight,
                                                         iterations=iterations))


def learn_pathwise(src: Config, r: reward.LearnedReward, env, expert, iterations: int, seed: int):
    """(Policy, TrainState) of MAIRL's pathwise learner (trainer.Mairl / MGAIL) with D frozen at r's params."""
    from mairl_jax.baselines.mgail import Mgail
    from mairl_jax.core.trainer import Mairl

    cfg = pathwise_config(src, iterations, seed)
    algo = (Mgail if src.algo == "gail" else Mairl)(cfg, env)
    state = jax.jit(algo.init)(jax.random.PRNGKey(seed), expert)
    state = state.replace(disc_params=r.params, disc_ema=r.params)
    chunk = algo.make_chunk()
    return algo.policy, run_chunks(lambda s: chunk(s, expert), state, iterations, cfg.train.iters_per_chunk)


# --- scoring ----------------------------------------------------------------------------------------------------
def true_returns(env, act_fn, key, episodes: int) -> float:
    return float(jnp.mean(jax.jit(lambda k: evaluate.episode_returns(env, act_fn, k, episodes))(key)))


def references(env, source_env, gamma: float, key, episodes: int) -> dict:
    """Mean true returns on env of: the changed-dynamics expert, random actions, the source env's expert."""
    expert = evaluate.tabular_act_fn(gw.expert_policy(env, gamma))
    old = evaluate.tabular_act_fn(gw.expert_policy(source_env, gamma))
    return {"expert": true_returns(env, expert, key, episodes),
            "random": true_returns(env, evaluate.random_act_fn(env.spec), key, episodes),
            "source_expert": true_returns(env, old, key, episodes),
            "expert_greedy": greedy_expert_return(env, gamma, key, episodes)}


def greedy_expert_return(env, gamma: float, key, episodes: int) -> float:
    """The changed-dynamics expert's argmax policy (what the mean-action scores compare with; it can beat the
    temperature-1 soft expert, so normalized mean-action returns above 1 are possible)."""
    pi = gw.expert_policy(env, gamma)
    return true_returns(env, evaluate.tabular_act_fn(np.eye(pi.shape[1])[pi.argmax(1)]), key, episodes)


def score(env, policy, params, norm, refs: dict, key, episodes: int) -> dict:
    norm_ret = lambda x: (x - refs["random"]) / (refs["expert"] - refs["random"])
    out = {}
    for det in (True, False):
        ret = true_returns(env, evaluate.policy_act_fn(policy, params, norm, det), key, episodes)
        tag = "mean_action" if det else "stochastic"
        out[f"return_{tag}"], out[f"normalized_{tag}"] = ret, norm_ret(ret)
    return out


def transfer_one(name: str, args, seed: int, env, refs: dict, save=lambda row: None) -> dict:
    """Source summary, reward recovery and the two learners' scores of one source and seed."""
    from mairl_jax.run.inputs import load_expert

    src_cfg = source_config(name, args.preset, seed, Path(args.root))
    summary = train_source(src_cfg, args.partial_sources)
    r = reward.load(src_cfg.run_dir)
    _, _, expert = load_expert(src_cfg, None)
    row = {"source_normalized_return": summary.get("normalized_return"),
           "source_reward_pearson": summary.get("reward_pearson"), "source_return": summary.get("return_mean")}
    if "partial_source_iteration" in summary:
        row["partial_source_iteration"] = summary["partial_source_iteration"]
    key = jax.random.PRNGKey(10_000 + seed)
    for learner in args.learners:
        t0 = time.time()
        if learner == "ppo":
            policy, state = learn_ppo(src_cfg, r, env, args.ppo_iterations, seed)
        else:
            policy, state = learn_pathwise(src_cfg, r, env, expert, args.pathwise_iterations, seed)
        row[learner] = {**score(env, policy, state.policy_params, state.norm, refs, key, args.eval_episodes),
                        "wall_s": round(time.time() - t0, 1)}
        print(f"{name} seed {seed} {learner}: normalized {row[learner]['normalized_mean_action']:.3f} (mean action) "
              f"{row[learner]['normalized_stochastic']:.3f} (stochastic)", flush=True)
        save(row)  # after every learner: a long run stopped later keeps what it measured
    return row


def aggregate(rows: dict, learners) -> dict:
    """{source: {learner: {mean_action / stochastic: {mean, std, seeds} of the normalized returns}}} over the seeds
    that ran that learner."""
    out = {}
    for name, by_seed in rows.items():
        out[name] = {}
        for learner in learners:
            for tag in ("mean_action", "stochastic"):
                vals = [r[learner][f"normalized_{tag}"] for r in by_seed.values() if learner in r]
                if vals:
                    out[name].setdefault(learner, {})[tag] = {"mean": float(np.mean(vals)), "std": float(np.std(vals)),
                                                              "seeds": len(vals)}
    return out


def merge(paths, out: Path) -> dict:
    """One record from transfer JSONs of the same setting run as separate processes (e.g. one per source)."""
    records = [json.loads(Path(p).read_text()) for p in paths]
    keys = ("blocked", "preset", "references")  # must agree (the greedy expert is recomputed where missing)
    setting = lambda r: (r["blocked"], r["preset"], {k: v for k, v in r["references"].items() if k != "expert_greedy"})
    if any(setting(r) != setting(records[0]) for r in records):
        raise SystemExit(f"error: --merge files differ in {', '.join(keys)}")
    rows: dict = {}
    for r in records:  # the same source and seed in several files (e.g. one per learner): their rows join
        for name, runs in r["runs"].items():
            for seed, row in runs.items():
                rows.setdefault(name, {}).setdefault(seed, {}).update(row)
    refs = records[0]["references"]
    if "expert_greedy" not in refs:  # files written before it was recorded
        env = gw.make_gridworld(blocked=tuple(records[0]["blocked"]))
        gamma = preset_config("gridworld", records[0]["preset"]).train.gamma
        refs = {**refs, "expert_greedy": greedy_expert_return(env, gamma, jax.random.PRNGKey(99), 1000)}
    greedy_norm = (refs["expert_greedy"] - refs["random"]) / (refs["expert"] - refs["random"])
    learners = sorted({k for runs in rows.values() for row in runs.values() for k in row if k in LEARNERS})
    record = {**records[0], "references": refs, "expert_greedy_normalized": greedy_norm,
              "command": [r["command"] for r in records], "commit": [r["commit"] for r in records],
              "runs": rows, "wall_s": [r["wall_s"] for r in records], "summary": aggregate(rows, learners)}
    out.write_text(json.dumps(record, indent=1) + "\n")
    return record


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="paper", choices=("paper", "tiny"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--sources", nargs="+", default=list(SOURCES), choices=list(SOURCES))
    ap.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    ap.add_argument("--blocked", type=int, nargs="+", default=list(DEFAULT_BLOCKED), help="inner wall cells (0-24)")
    ap.add_argument("--ppo-iterations", type=int, default=200)
    ap.add_argument("--pathwise-iterations", type=int, default=300)
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--root", default="runs/transfer", help="source run dirs")
    ap.add_argument("--out", default="docs/results/transfer.json")
    ap.add_argument("--partial-sources", action="store_true",
                    help="use a source run stopped early (checkpoints, no summary.json) as it is")
    ap.add_argument("--merge", nargs="+", default=None, help="combine these transfer JSONs into --out (no runs)")
    args = ap.parse_args(argv)
    if args.merge:
        return merge(args.merge, Path(args.out))
    if any(not 0 <= c < gw.NUM_STATES for c in args.blocked) or len(set(args.blocked)) >= gw.NUM_STATES:
        raise SystemExit(f"error: --blocked cells must be distinct cell indices in 0..{gw.NUM_STATES - 1}")
    t0 = time.time()
    gamma = preset_config("gridworld", args.preset).train.gamma
    source_env, env = gw.make_gridworld(), gw.make_gridworld(blocked=tuple(args.blocked))
    refs = references(env, source_env, gamma, jax.random.PRNGKey(99), args.eval_episodes)
    print(f"changed GridWorld (blocked {args.blocked}): expert {refs['expert']:.3f}, random {refs['random']:.3f}, "
          f"source expert unchanged {refs['source_expert']:.3f}", flush=True)
    rows: dict = {}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def write() -> dict:
        done = sorted({k for runs in rows.values() for row in runs.values() for k in row if k in LEARNERS})
        record = {"command": "python -m experiments.transfer " + " ".join(sys.argv[1:] if argv is None else argv),
                  "commit": git_commit(short=True), "env": "gridworld", "blocked": args.blocked, "preset": args.preset,
                  "references": refs, "source_expert_normalized": (refs["source_expert"] - refs["random"]) /
                  (refs["expert"] - refs["random"]), "expert_greedy_normalized": (refs["expert_greedy"] -
                  refs["random"]) / (refs["expert"] - refs["random"]),
                  "summary": aggregate(rows, done), "runs": rows,
                  "wall_s": round(time.time() - t0, 1)}
        out.write_text(json.dumps(record, indent=1) + "\n")
        return record

    for name in args.sources:
        for seed in args.seeds:
            rows.setdefault(name, {})[str(seed)] = {}
            save = lambda row, name=name, seed=seed: (rows[name].__setitem__(str(seed), dict(row)), write())
            transfer_one(name, args, seed, env, refs, save)
    print(f"wrote {out}", flush=True)
    return write()


if __name__ == "__main__":
    main()
