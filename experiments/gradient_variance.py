"""Gradient-variance study (issue 14 item 2): per-env policy gradients of MAIRL's pathwise estimator (model,
imagined and sim modes) vs REINFORCE and PPO's surrogate, on the same learned reward, over horizons.

    python -m experiments.gradient_variance --env pointmass                     # CPU, minutes
    python -m experiments.gradient_variance --env halfcheetah --run-dir runs/hc-sa-1000 --envs 64 \
        --ref-envs 256 --estimators model imagined reinforce ppo                 # CPU-sized; GPU: larger --envs

Fixed parameters: the newest checkpoint of a MAIRL run dir (policy pi, discriminator D, model F, normaliser);
with no checkpoint there, a MAIRL run of --train-iterations (cpu preset) is trained first. Fixed start states:
N = --envs fresh resets from --seed. For each horizon H every estimator gives N per-env gradients of the
H-step objective J = sum_t gamma^k r_hat_t, r_hat = f(s, a, s') - alpha log pi (k: steps since the episode
start), each by `jax.vmap(jax.grad(...))` over envs seen as batches of one:
- model / imagined: rollout.model_objective (the trainer's replay, whole H-step segment, no truncation;
  imagined restarts F's rollout every H steps, i.e. never inside the segment) on the rollout collected from the
  start states (stored noise);
- sim: rollout.sim_objective through the differentiable env (pointmass; MJX with one solver iteration);
- reinforce: grad of sum_t gamma^k log pi(a_t|s_t) (G_t - b_t), G_t the discounted return-to-go of r_hat inside
  the episode, b_t its batch mean (stop-gradient);
- ppo: grad of baselines.ppo.ppo_loss's clipped surrogate at the collection parameters (ratio 1), advantages
  GAE(gamma, 0.95) of r_hat with V = 0 (a MAIRL run has no critic: PPO's first update), standardised over the
  batch (not per env, so that per-env gradients average to the batch gradient).
Statistics per (estimator, H) from the N per-env gradients g_n: trace of their covariance, the relative
variance tr Cov / ||mean g||^2 (scale-free), the cosine of the N-env mean to the reference and the mean cosine of
single-env gradients to it. References: each --reference estimator's gradient over --ref-envs other envs
(default sim and reinforce; keys cos_*_<reference>, unsuffixed = the first). sim is the pathwise gradient through
the true dynamics, REINFORCE the score-function one: both estimate the gradient of the same objective, but with
the clipped (censored-Gaussian) policy the pathwise derivative of -alpha log pi misses the jump of log pi at the
action bound (density inside, tail mass at +-1), so the two need not agree; `references_cosine` says how well
they do. halfcheetah on a CPU: --reference reinforce model. Writes --out (JSON) and --figure.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

from experiments.provenance import git_commit
from jax.flatten_util import ravel_pytree

ESTIMATORS = ("model", "imagined", "sim", "reinforce", "ppo")
HORIZONS = (1, 5, 10, 25, 50, 100)
GAE_LAMBDA = 0.95


# --- estimator-independent pieces ----------------------------------------------------------------------------
def per_env_grads(objective: Callable, params, data, env_axis) -> jax.Array:
    """[N, P] flat gradients of objective(params, data_n) for each env n, data_n the n-th slice of data along
    env_axis (a pytree of axes, as vmap's in_axes) kept as a batch of one; objective -> [] (a mean over envs)."""
    def one(d):
        # env_axis is a prefix of data: each of its leaves applies to a whole subtree
        d1 = jax.tree.map(lambda ax, sub: jax.tree.map(lambda x: jnp.expand_dims(x, ax), sub), env_axis, d)
        return ravel_pytree(jax.grad(objective)(params, d1))[0]
    return jax.vmap(one, in_axes=(env_axis,))(data)


def batch_grad(objective: Callable, params, data) -> jax.Array:
    """[P] flat gradient of the batch objective (the mean over all envs of data)."""
    return ravel_pytree(jax.grad(objective)(params, data))[0]


def cosine(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.dot(a, b) / (jnp.linalg.norm(a) * jnp.linalg.norm(b) + 1e-30)


def gradient_stats(grads: jax.Array, reference: jax.Array) -> dict:
    """grads [N, P] per-env gradients, reference [P] -> trace_cov, rel_var, cos_batch, cos_single, norms."""
    mean = grads.mean(0)
    tr = jnp.sum(jnp.var(grads, axis=0, ddof=1))
    single = jax.vmap(lambda g: cosine(g, reference))(grads)
    return {"trace_cov": float(tr), "rel_var": float(tr / (jnp.dot(mean, mean) + 1e-30)),
            "cos_batch": float(cosine(mean, reference)), "cos_single": float(jnp.mean(single)),
            "mean_norm": float(jnp.linalg.norm(mean)), "reference_norm": float(jnp.linalg.norm(reference))}


def episode_weights(rollout, gamma: float) -> jax.Array:
    """gamma^k [T, N], k = steps since the episode (re)started inside the segment (as model_objective weights)."""
    from mairl_jax.core.rollout import segment_flags

    restart, _ = segment_flags(rollout, 0)

    def body(w, r):
        w = jnp.where(r, 1.0, w)
        return w * gamma, w

    return jax.lax.scan(body, jnp.ones(rollout.term.shape[1]), restart)[1]


# --- the estimators on a MAIRL state --------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Study:
    """A MAIRL trainer (config, env) with its fixed state; `diff_env` the differentiable env of the sim mode."""

    algo: object  # trainer.Mairl
    state: object  # state.TrainState
    diff_env: object = None

    def fns(self, policy_params):
        from mairl_jax.core.rollout import network_fns

        a, s = self.algo, self.state
        return network_fns(policy_params, s.dyn_params, s.disc_params, s.norm, a.policy, a.dynamics, a.disc)

    def spec(self, horizon: int, imagined: bool):
        from mairl_jax.core.rollout import PathwiseSpec

        t = self.algo.cfg.train
        return PathwiseSpec(gamma=t.gamma, entropy_weight=t.entropy_weight, imagined=imagined,
                            truncation=horizon if imagined else 0)

    def r_hat(self, rollout) -> jax.Array:
        """The learned policy reward [T, N] of the real transitions, f - alpha log pi (no gradient)."""
        from mairl_jax.nets.discriminator import generator_reward

        f = self.fns(self.state.policy_params).f(rollout.obs, rollout.act, rollout.next_obs, rollout.term)
        return jax.lax.stop_gradient(generator_reward(f, rollout.logp, self.algo.cfg.train.entropy_weight))

    def pathwise(self, horizon: int, imagined: bool) -> Callable:
        """J(policy_params, rollout [T, n]) of model_objective."""
        from mairl_jax.core.rollout import model_objective

        spec = self.spec(horizon, imagined)

        def objective(p, rollout):
            carry0 = self.algo.dynamics.initial_carry(rollout.obs.shape[1:2])
            return model_objective(self.fns(p), rollout, self.state.norm, carry0, spec)[0]
        return objective

    def sim(self, horizon: int) -> Callable:
        """J(policy_params, (env_state [n], key)) of sim_objective (its own noise from key)."""
        from mairl_jax.core.rollout import sim_objective

        a, s, spec = self.algo, self.state, self.spec(horizon, False)
        return lambda p, d: sim_objective(p, s.disc_params, self.diff_env, d[0], d[1][0], horizon, s.norm, a.policy,
                                          a.disc, spec)[0]

    def score_data(self, rollout, kind: str):
        """(rollout, weights [T, N], advantages [T, N]) of the score-function estimators on this batch."""
        from mairl_jax.baselines.ppo import gae

        gamma, r = self.algo.cfg.train.gamma, self.r_hat(rollout)
        zero = jnp.zeros_like(r)
        lam = 1.0 if kind == "reinforce" else GAE_LAMBDA
        adv, _ = gae(r, zero, zero, rollout.term, rollout.trunc, gamma, lam)
        if kind == "reinforce":
            return rollout, episode_weights(rollout, gamma), adv - adv.mean(1, keepdims=True)
        return rollout, jnp.ones_like(r), (adv - adv.mean()) / (adv.std() + 1e-8)

    def reinforce(self) -> Callable:
        """J(policy_params, (rollout, w, A)) = mean over envs of sum_t w_t log pi(a_t|s_t) A_t."""
        a, norm = self.algo, self.state.norm

        def objective(p, d):
            rollout, w, adv = d
            logp = a.policy.log_prob(p, norm.obs(rollout.obs), rollout.act)
            return jnp.sum(w * logp * adv) / rollout.obs.shape[1]
        return objective

    def ppo(self) -> Callable:
        """J(policy_params, (rollout, w, A)) = -(PPO's clipped surrogate loss) of baselines.ppo.ppo_loss."""
        from mairl_jax.baselines.ppo import PpoConfig, _ValueNet, ppo_loss

        cfg = PpoConfig(normalize_adv=False, ent_coef=0.0, vf_coef=0.0)
        value_net = _ValueNet(cfg.value_hidden, cfg.value_depth)
        norm = self.state.norm
        v_params = value_net.init(jax.random.PRNGKey(0), jnp.zeros(norm.obs_mean.shape))

        def objective(p, d):
            rollout, _, adv = d
            flat = lambda x: x.reshape(-1, *x.shape[2:])
            batch = {"obs_n": norm.obs(flat(rollout.obs)), "act": flat(rollout.act), "logp_old": flat(rollout.logp),
                     "adv": flat(adv), "ret": jnp.zeros(adv.size), "eps": flat(rollout.eps)}
            loss = ppo_loss({"policy": p, "value": v_params}, self.algo.policy, value_net, cfg, batch)[0]
            return -loss * rollout.obs.shape[0]  # ppo_loss averages over T*n: undo the 1/T (a sum over steps)
        return objective


# --- one horizon ----------------------------------------------------------------------------------------------
def estimator_inputs(study: Study, name: str, horizon: int, key: jax.Array, n: int):
    """(objective, data, env_axis) of one estimator on n fresh start states from key (collection noise too)."""
    from mairl_jax.core.rollout import collect

    k_start, k_noise = jax.random.split(key)
    starts = jax.random.split(k_start, n)
    if name == "sim":
        states = jax.vmap(study.diff_env.reset)(starts)
        return study.sim(horizon), (states, jax.random.split(k_noise, n)), (0, 0)
    a, s = study.algo, study.state
    states = jax.vmap(a.env.reset)(starts)
    _, rollout = collect(a.env, a.policy, s.norm, s.policy_params, states, k_noise, horizon)
    if name in ("model", "imagined"):
        return study.pathwise(horizon, name == "imagined"), rollout, 1
    objective = study.reinforce() if name == "reinforce" else study.ppo()
    return objective, study.score_data(rollout, name), (1, 1, 1)


def horizon_stats(study: Study, horizon: int, estimators, n_envs: int, ref_envs: int, reference: str,
                  seed: int) -> dict:
    """{estimator: stats} at one horizon: gradient_stats against each reference (keys suffixed _<reference>, the
    first reference also unsuffixed); each reference gradient from ref_envs other start states."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), horizon)
    k_batch, k_ref = jax.random.split(key)
    p = study.state.policy_params
    refs = {}
    for name in reference:
        objective, data, _ = estimator_inputs(study, name, horizon, k_ref, ref_envs)
        refs[name] = jax.jit(batch_grad, static_argnums=0)(objective, p, data)
    out = {}
    for name in estimators:
        objective, data, axis = estimator_inputs(study, name, horizon, k_batch, n_envs)
        grads = jax.jit(per_env_grads, static_argnums=(0, 3))(objective, p, data, axis)
        out[name] = {}
        for i, (ref_name, ref) in enumerate(refs.items()):
            st = gradient_stats(grads, ref)
            out[name].update({**(st if i == 0 else {}), **{f"{k}_{ref_name}": v for k, v in st.items()
                                                            if k.startswith("cos") or k == "reference_norm"}})
        cos = " ".join(f"cos_batch_{r}={out[name]['cos_batch_' + r]:.3f}" for r in refs)
        print(f"H={horizon:3d} {name:9s} rel_var={out[name]['rel_var']:.3g} {cos} "
              f"cos_single={out[name]['cos_single']:.3f}", flush=True)
    if len(refs) > 1:
        names = list(refs)
        out["references_cosine"] = float(cosine(refs[names[0]], refs[names[1]]))
    return out


# --- the run the parameters come from -------------------------------------------------------------------------
def mairl_run(args):
    """(Mairl, SavedRun) of args.run_dir's newest checkpoint; trains a MAIRL run (--train-preset, default cpu)
    there first if it has none."""
    from mairl_jax.run import runner
    from mairl_jax.config import preset_config
    from mairl_jax.reuse.saved_run import open_run
    from mairl_jax.core.trainer import Mairl

    run_dir = Path(args.run_dir)
    if not (run_dir / "checkpoints").is_dir():
        cfg = preset_config(args.env, args.train_preset, reward_input=args.reward_input, run_dir=str(run_dir))
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, iterations=args.train_iterations))
        print(f"no checkpoint in {run_dir}: training MAIRL({args.reward_input}) for {args.train_iterations} "
              "iterations first", flush=True)
        runner.run(cfg)
    run = open_run(run_dir)
    if run.cfg.algo != "mairl":
        raise SystemExit(f"error: {run_dir} is a {run.cfg.algo} run; the study needs MAIRL's F and D")
    return Mairl(run.cfg, run.env), run


def differentiable_env(cfg):
    from envs import registry

    if cfg.env == "pointmass":
        return registry.make("pointmass")
    return registry.make(cfg.env, backend="mjx", differentiable=True)


def plot(results: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = (("rel_var", "relative variance tr Cov / |mean|^2", "log"), ("cos_batch", "cosine of the N-env mean "
            "to the reference", "linear"), ("cos_single", "mean cosine of one env's gradient", "linear"))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    horizons = sorted(int(h) for h in results)
    for ax, (k, label, scale) in zip(axes, keys):
        for name in [n for n in results[str(horizons[0])] if n != "references_cosine"]:
            ax.plot(horizons, [results[str(h)][name][k] for h in horizons], "o-", label=name)
        ax.set(xscale="log", yscale=scale, xlabel="horizon H", title=label)
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> None:
    import sys

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="pointmass")
    ap.add_argument("--run-dir", default=None, help="MAIRL run dir (default runs/gradvar-<env>)")
    ap.add_argument("--reward-input", default="s", choices=("s", "s,a"), help="only when training a run first")
    ap.add_argument("--train-iterations", type=int, default=200, help="only when training a run first")
    ap.add_argument("--train-preset", default="cpu", choices=("cpu", "paper", "tiny"), help="only when training first")
    ap.add_argument("--envs", type=int, default=256, help="N: per-env gradients per estimator and horizon")
    ap.add_argument("--ref-envs", type=int, default=2048, help="envs of the reference gradient")
    ap.add_argument("--horizons", type=int, nargs="+", default=list(HORIZONS))
    ap.add_argument("--estimators", nargs="+", default=list(ESTIMATORS), choices=ESTIMATORS)
    ap.add_argument("--reference", nargs="+", default=["sim", "reinforce"], choices=ESTIMATORS,
                    help="reference estimators (the first is the plotted one)")
    ap.add_argument("--entropy-weight", type=float, default=None, help="alpha of r_hat (default: the run's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="docs/results/gradvar.json", help="JSON, one entry per env (others kept)")
    ap.add_argument("--figure", default=None, help="default docs/results/gradvar_<env>.png")
    args = ap.parse_args(argv)
    args.run_dir = args.run_dir or f"runs/gradvar-{args.env}"
    t0 = time.time()
    algo, run = mairl_run(args)
    if args.entropy_weight is not None:  # r_hat = f - alpha log pi with another alpha than the run's
        train = dataclasses.replace(run.cfg.train, entropy_weight=args.entropy_weight)
        algo = type(algo)(dataclasses.replace(run.cfg, train=train), algo.env)
    needs_sim = "sim" in args.estimators or "sim" in args.reference
    study = Study(algo, run.state, differentiable_env(run.cfg) if needs_sim else None)
    results = {str(h): horizon_stats(study, h, args.estimators, args.envs, args.ref_envs, args.reference, args.seed)
               for h in args.horizons}
    out = Path(args.out)
    record = json.loads(out.read_text()) if out.exists() else {}
    key = args.env if args.entropy_weight is None else f"{args.env}_alpha{args.entropy_weight:g}"
    record[key] = {
        "command": "python -m experiments.gradient_variance " + " ".join(sys.argv[1:] if argv is None else argv),
        "commit": git_commit(short=True), "run_dir": str(args.run_dir), "run_iteration": run.step,
        "reward_input": run.cfg.reward_input, "entropy_weight": algo.cfg.train.entropy_weight, "envs": args.envs,
        "ref_envs": args.ref_envs,
        "reference": args.reference, "seed": args.seed, "wall_s": round(time.time() - t0, 1), "results": results}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n")
    figure = Path(args.figure or out.parent / f"gradvar_{key}.png")
    plot(results, figure, f"{args.env}: per-env policy gradients, MAIRL run {args.run_dir} (iteration {run.step}), "
                          f"N={args.envs}, reference {args.reference[0]} over {args.ref_envs} envs")
    print(f"wrote {out} and {figure}", flush=True)


if __name__ == "__main__":
    main()
