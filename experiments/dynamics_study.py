"""Dynamics-model study: attention (the paper's), attention with affine tokens, MLP and GRU forward models trained
on one buffer of real transitions, scored by k-step open-loop error and by their Jacobians against the MJX step.

    python -m experiments.dynamics_study --envs halfcheetah ant --updates 3000 --batch 256

Per env: one buffer = the shipped expert demonstrations (mairl_jax/data/experts/ENV.npz) + rollouts of MAIRL's
initial policy (the expert's action marginal, what a MAIRL buffer holds first) on the MJX env. Episodes are split
into train / held-out; every model gets the same transitions, updates, batch (GRU: batch / seq_len sequences of
seq_len steps, the same transitions per update) and learning rate, with the MLP and GRU widths chosen so that their
parameter counts are within 10% of the paper's attention model. Metrics on held-out real segments:
- k-step open-loop error, k in KS: start at the true s_0, feed the true actions, predict k steps with the model's
  own states; mean over dims of ((s_hat_k - s_k) / obs_std)^2 (expert-normalised units), mean / median over segments.
- Jacobian errors at held-out states (GRU carry built on the 10 preceding true steps, as in `model` mode):
  ||dF/ds - dE/ds|| / ||dE/ds|| and the same for d/da (Frobenius, in normalised coordinates), and for d/ds also
  relative to ||dE/ds - I|| (the state CHANGE, which the identity part of dE/ds otherwise hides), where E is the MJX
  step differentiated by jax.jacfwd with the env's own solver (`env`) and with sim mode's one solver iteration (`sim`).
Writes docs/results/dynamics.json (--out) and a figure of the k-step error (--figure).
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
import optax

from experiments.provenance import git_commit
from experiments.dynamics_metrics import KS, finite_or_none, jacobian_errors, jacobians, k_step_summary, open_loop_errors  # noqa: F401
from mairl_jax import data
from mairl_jax.nets import normalizer
from mairl_jax.config import DynamicsConfig, PolicyConfig
from mairl_jax.nets.dynamics import DynamicsModel
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.nets.policy import Policy
from mairl_jax.core.rollout import collect
from mairl_jax.types import Transitions
from mairl_jax.run.inputs import EXPERTS_DIR

JAC_START = 10  # Jacobians are taken at this step of a held-out segment (the GRU carry has seen the steps before)
EXPERTS = EXPERTS_DIR


@dataclasses.dataclass(frozen=True)
class Episodes:
    """Real trajectories: obs[i] [L_i + 1, do], act[i] [L_i, da], source[i] ('expert' | 'policy')."""

    obs: list
    act: list
    source: list


@dataclasses.dataclass(frozen=True)
class Split:
    """Training transitions [M, ...], GRU window starts [W] into them, held-out segments obs [S, L+1, do], act [S, L, da]."""

    train: Transitions
    window_starts: np.ndarray
    test_obs: np.ndarray
    test_act: np.ndarray
    test_source: np.ndarray


# --- data --------------------------------------------------------------------------------------------------------
def expert_episodes(env_name: str, demos_path: str | None) -> Episodes:
    """The shipped (or given) demonstrations as Episodes."""
    demos = data.load(demos_path or EXPERTS / f"{env_name}.npz", env=env_name)
    eps = [demos.episode(i) for i in range(demos.num_episodes)]
    return Episodes([e[0] for e in eps], [e[1] for e in eps], ["expert"] * len(eps))


def policy_episodes(env, norm: Normalizer, key: jax.Array, num_envs: int, steps: int) -> Episodes:
    """Rollouts of MAIRL's initial policy (expert action marginal) for `steps` steps of num_envs envs, cut at done."""
    policy = Policy(PolicyConfig(), env.spec.act_dim, discrete=False)
    k_pol, k_env, k_run = jax.random.split(key, 3)
    params = policy.init(k_pol, env.spec.obs_dim, norm)
    state = jax.vmap(env.reset)(jax.random.split(k_env, num_envs))
    _, ro = jax.jit(collect, static_argnums=(0, 1, 6))(env, policy, norm, params, state, k_run, steps)
    obs, act, nxt = np.asarray(ro.obs), np.asarray(ro.act), np.asarray(ro.next_obs)
    done = np.asarray(ro.term + ro.trunc) > 0
    out = Episodes([], [], [])
    for n in range(num_envs):
        ends = [t + 1 for t in np.flatnonzero(done[:, n])] + ([steps] if not done[-1, n] else [])
        start = 0
        for end in ends:
            if end - start >= 2:
                out.obs.append(np.concatenate([obs[start:end, n], nxt[end - 1:end, n]]))
                out.act.append(act[start:end, n])
                out.source.append("policy")
            start = end
    return out


def split(episodes: Episodes, test_fraction: float, seg_len: int, seq_len: int, seed: int) -> Split:
    """Held-out episodes (per source, at least one each) give non-overlapping segments of seg_len steps; the others
    give the training transitions and the GRU's windows of seq_len steps inside one episode."""
    rng = np.random.default_rng(seed)
    test = set()
    for src in sorted(set(episodes.source)):
        idx = [i for i, s in enumerate(episodes.source) if s == src]
        test |= set(rng.permutation(idx)[: max(1, round(test_fraction * len(idx)))].tolist())
    obs, act, nxt, starts, t_obs, t_act, t_src, m = [], [], [], [], [], [], [], 0
    for i, (o, a) in enumerate(zip(episodes.obs, episodes.act)):
        if i in test:
            for s in range(0, len(a) - seg_len + 1, seg_len):
                t_obs.append(o[s:s + seg_len + 1]), t_act.append(a[s:s + seg_len]), t_src.append(episodes.source[i])
            continue
        obs.append(o[:-1]), act.append(a), nxt.append(o[1:])
        starts.extend(range(m, m + len(a) - seq_len + 1))
        m += len(a)
    if not t_obs:
        raise ValueError(f"no held-out episode has {seg_len} steps; lower --segment or raise --policy-steps")
    cat = lambda xs: jnp.asarray(np.concatenate(xs).astype(np.float32))
    train = Transitions(obs=cat(obs), act=cat(act), next_obs=cat(nxt), term=jnp.zeros(m))
    return Split(train, np.asarray(starts), np.stack(t_obs), np.stack(t_act), np.asarray(t_src))


# --- models ------------------------------------------------------------------------------------------------------
def n_params(model: DynamicsModel) -> int:
    """Number of parameters of a model."""
    shapes = jax.eval_shape(model.init, jax.random.PRNGKey(0))
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(shapes)))


def matched_models(base: DynamicsConfig, obs_dim: int, act_dim: int) -> dict:
    """{name: DynamicsModel}: the paper's attention (base), attention with affine tokens (same d_model / hidden) and
    MLP / GRU whose hidden width gives the parameter count closest to the paper's attention (within 10%, checked)."""
    make = lambda **kw: DynamicsModel(dataclasses.replace(base, **kw), obs_dim, act_dim, discrete=False)
    models = {"attention": make(kind="attention", embedding="mlp"),
              "attention_affine": make(kind="attention", embedding="affine")}
    target = n_params(models["attention"])
    for kind in ("mlp", "gru"):
        count = lambda h: n_params(make(kind=kind, hidden=h))
        hi = 4  # the parameter count grows with the width: double, then bisect for the first width >= target
        while count(hi) < target:
            hi *= 2
        lo = hi // 2
        while lo < hi:
            mid = (lo + hi) // 2
            lo, hi = (mid + 1, hi) if count(mid) < target else (lo, mid)
        best = min((max(lo - 1, 1), lo), key=lambda h: abs(count(h) - target))
        models[kind] = make(kind=kind, hidden=best)
        if abs(n_params(models[kind]) - target) > 0.1 * target:
            raise ValueError(f"no {kind} width within 10% of {target} parameters")
    return models


def train_model(model: DynamicsModel, sp: Split, norm: Normalizer, key, updates: int, batch: int, lr: float):
    """`updates` Adam steps on the training transitions (GRU: batch // seq_len windows). Returns (params, loss curve)."""
    tx = optax.adam(lr)
    seq = model.cfg.seq_len
    starts = jnp.asarray(sp.window_starts)

    def loss(p, k):
        if model.cfg.kind == "gru":
            w = starts[jax.random.randint(k, (max(batch // seq, 1),), 0, starts.shape[0])]
            b = jax.tree.map(lambda x: x[w[None, :] + jnp.arange(seq)[:, None]], sp.train)
            return model.sequence_loss(p, b, jnp.zeros(b.term.shape), norm)[0]
        b = jax.tree.map(lambda x: x[jax.random.randint(k, (batch,), 0, x.shape[0])], sp.train)
        return model.loss(p, b, norm)[0]

    def one(c, k):
        p, o = c
        value, g = jax.value_and_grad(loss)(p, k)
        u, o = tx.update(g, o, p)
        return (optax.apply_updates(p, u), o), value

    k_init, k_run = jax.random.split(key)
    p = model.init(k_init)
    (p, _), curve = jax.jit(lambda p, ks: jax.lax.scan(one, (p, tx.init(p)), ks))(p, jax.random.split(k_run, updates))
    return p, np.asarray(curve)


def model_step(model: DynamicsModel, params, norm: Normalizer):
    """(carry, s [..., do], a [..., da]) -> (carry, s' [..., do]) in raw units."""
    return lambda c, s, a: model.predict_next(params, c, s, a, norm)


# --- the MJX step as a function of (obs, act) ---------------------------------------------------------------------
def mjx_step_fn(env_name: str, solver: str):
    """env_fn(s [do], a [da]) -> s' [do]: brax's pipeline_init at (q, qd) read from the observation (the excluded
    root positions set to 0: the dynamics are translation invariant), one env step (pipeline_step), its observation.
    solver 'env': the env's own solver settings; 'sim': sim mode's (opt.iterations = 1, envs/brax_envs.py)."""
    from envs import registry

    env = getattr(registry.make(env_name, differentiable=solver == "sim"), "brax_env", None)
    if env is None:
        raise ValueError(f"{env_name} is not a brax env; no Jacobian reference for it")
    nq, nv = int(env.sys.nq), int(env.sys.nv)
    first = jax.jit(env.reset)(jax.random.PRNGKey(0))
    skip = nq + nv - first.obs.shape[0]
    ps = first.pipeline_state
    if skip < 0 or not np.allclose(first.obs, np.concatenate([ps.q[skip:], ps.qd]), atol=1e-5):
        raise ValueError(f"{env_name}'s observation is not (q[{skip}:], qd); no Jacobian reference for it")

    def env_fn(s, a):
        q = jnp.concatenate([jnp.zeros(skip), s[:nq - skip]])
        state = env.pipeline_step(env.pipeline_init(q, s[nq - skip:]), a)
        return jnp.concatenate([state.q[skip:], state.qd])

    return env_fn


# --- the study -----------------------------------------------------------------------------------------------------
def jacobian_states(sp: Split, n_jac: int):
    """(obs [n, do], act [n, da]) at step JAC_START of the first n_jac held-out segments, and that step."""
    j0 = min(JAC_START, sp.test_act.shape[1] - 1)
    return jnp.asarray(sp.test_obs[:n_jac, j0]), jnp.asarray(sp.test_act[:n_jac, j0]), j0


def evaluate_model(model, params, sp: Split, norm: Normalizer, env_jacs: dict, n_jac: int) -> dict:
    """k-step errors on all held-out segments; Jacobian errors against env_jacs {solver: Jacobians at
    jacobian_states(sp, n_jac)}."""
    step = model_step(model, params, norm)
    obs, act = jnp.asarray(sp.test_obs), jnp.asarray(sp.test_act)
    err = np.asarray(jax.jit(lambda o, a: open_loop_errors(step, model.initial_carry(o.shape[:1]), o, a, norm.obs_std))(obs, act))
    out = {"k_step": k_step_summary(err), "k_step_by_source": {
        src: k_step_summary(err[:, sp.test_source == src]) for src in sorted(set(sp.test_source.tolist()))}}
    j0 = jacobian_states(sp, n_jac)[2]
    o_j, a_j = obs[:n_jac], act[:n_jac]

    def warm(c, xs):  # teacher-forced carry over the true steps before j0, as model mode runs F on real states
        s, a = xs
        return step(c, s, a)[0], None

    carry, _ = jax.lax.scan(warm, model.initial_carry(o_j.shape[:1]), (jnp.swapaxes(o_j[:, :j0], 0, 1), jnp.swapaxes(a_j[:, :j0], 0, 1)))
    model_fn = lambda i, s, a: step(carry[i], s, a)[1]
    model_j = jax.jit(lambda s, a: jacobians(model_fn, s, a, norm.obs_std, norm.act_std))(o_j[:, j0], a_j[:, j0])
    out["jacobian"] = {}
    for solver, env_j in env_jacs.items():
        errs = jacobian_errors(model_j, env_j)
        out["jacobian"][solver] = {k: {"mean": finite_or_none(np.mean(v)), "median": finite_or_none(np.median(v))} for k, v in errs.items()}
    return out


def study_env(env_name: str, args) -> dict:
    """Every model on one env: data, training, metrics."""
    from envs import registry

    t0 = time.time()
    expert = expert_episodes(env_name, None)
    norm = normalizer.fit(*(jnp.asarray(np.concatenate(x)) for x in (
        [o[:-1] for o in expert.obs], expert.act, [o[1:] for o in expert.obs])))
    pol = policy_episodes(registry.make(env_name), norm, jax.random.PRNGKey(args.seed), args.policy_envs, args.policy_steps)
    eps = Episodes(expert.obs + pol.obs, expert.act + pol.act, expert.source + pol.source)
    base = DynamicsConfig(d_model=args.d_model, heads=args.heads, hidden=args.hidden, loss=args.loss, seq_len=args.seq_len)
    sp = split(eps, args.test_fraction, max(KS), base.seq_len, args.seed)
    print(f"[{env_name}] {sp.train.obs.shape[0]} training transitions, {sp.test_obs.shape[0]} held-out segments "
          f"({time.time() - t0:.0f} s)", flush=True)
    s_j, a_j, _ = jacobian_states(sp, args.jac_states)
    env_jacs, no_jacobian = {}, None
    for solver in args.jac_solvers:  # once per env and solver: the MJX Jacobian compiles for minutes on a CPU
        try:
            env_fn = mjx_step_fn(env_name, solver)
        except ValueError as e:  # e.g. an observation with more than (q, qd): k-step errors only
            no_jacobian = str(e)
            break
        env_jacs[solver] = jax.jit(lambda s, a: jacobians(lambda i, x, y: env_fn(x, y), s, a, norm.obs_std,
                                                          norm.act_std))(s_j, a_j)
    models = matched_models(base, sp.train.obs.shape[1], sp.train.act.shape[1])
    result = {"data": {"train_transitions": int(sp.train.obs.shape[0]), "held_out_segments": int(sp.test_obs.shape[0]),
                       "held_out_by_source": {s: int((sp.test_source == s).sum()) for s in sorted(set(sp.test_source.tolist()))},
                       "policy_episodes": len(pol.obs), "expert_episodes": len(expert.obs)},
              "jacobian_reference": no_jacobian or "jax.jacfwd of the MJX step", "models": {}}
    for i, name in enumerate(n for n in models if n in args.models):
        m, t1 = models[name], time.time()
        params, curve = train_model(m, sp, norm, jax.random.PRNGKey(args.seed + 1 + i), args.updates, args.batch, args.lr)
        train_s = time.time() - t1
        res = evaluate_model(m, params, sp, norm, env_jacs, args.jac_states)
        res.update(params=n_params(m), hidden=m.cfg.hidden, d_model=m.cfg.d_model if m.cfg.kind == "attention" else None,
                   final_train_loss=finite_or_none(curve[-max(len(curve) // 20, 1):].mean()), train_s=round(train_s, 1))
        result["models"][name] = res
        print(f"[{env_name}] {name} ({res['params']} params, {train_s:.0f} s): k-step {res['k_step']}, "
              f"jacobian {res['jacobian']}", flush=True)
    return result


def plot(results: dict, path: Path) -> None:
    """Mean k-step error over k (log-log), one panel per env, one line per model."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = list(results["envs"])
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.6), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for name, r in results["envs"][env]["models"].items():
            ks = [int(k) for k in r["k_step"]]
            ys = [r["k_step"][str(k)]["mean"] for k in ks]
            ax.plot(ks, [np.nan if y is None else y for y in ys], marker="o", label=f"{name} ({r['params'] / 1e3:.1f}k)")
        ax.set(xscale="log", yscale="log", xlabel="k (open-loop steps)", ylabel="normalised MSE at step k", title=env)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def table(results: dict) -> str:
    """Markdown: per env and model, parameters, mean k-step error per k and median Jacobian errors (first solver)."""
    lines = []
    for env, r in results["envs"].items():
        solvers = sorted({s for m in r["models"].values() for s in m["jacobian"]})
        head = ["model", "params", *[f"k={k}" for k in results["ks"]], *[f"J{x} {s}" for s in solvers for x in ("s", "s-I", "a")]]
        lines += [f"**{env}** ({r['data']['train_transitions']} training transitions, {r['data']['held_out_segments']} "
                  f"held-out segments; Jacobians: {r['jacobian_reference']})", "", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]
        for name, m in r["models"].items():
            ks = [m["k_step"].get(str(k), {}).get("mean") for k in results["ks"]]
            js = [m["jacobian"][s][x]["median"] for s in solvers for x in ("s", "s_delta", "a")]
            lines.append("| " + " | ".join([name, str(m["params"]), *("inf" if v is None else f"{v:.3g}" for v in ks + js)]) + " |")
        lines.append("")
    return "\n".join(lines)


def _parse(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["halfcheetah", "ant"])
    p.add_argument("--models", nargs="+", default=["attention", "attention_affine", "mlp", "gru"])
    p.add_argument("--updates", type=int, default=3000, help="Adam updates per model")
    p.add_argument("--batch", type=int, default=256, help="transitions per update")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--d-model", type=int, default=64)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--hidden", type=int, default=32, help="attention decoder width (MLP / GRU widths are matched)")
    p.add_argument("--loss", choices=["nll", "mse"], default="nll")
    p.add_argument("--seq-len", type=int, default=8, help="GRU training windows")
    p.add_argument("--policy-envs", type=int, default=16)
    p.add_argument("--policy-steps", type=int, default=1000)
    p.add_argument("--test-fraction", type=float, default=0.2)
    p.add_argument("--jac-states", type=int, default=32)
    p.add_argument("--jac-solvers", nargs="+", choices=["env", "sim"], default=["env", "sim"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="docs/results/dynamics.json", help="JSON (and a .md table beside it)")
    p.add_argument("--figure", default="docs/results/dynamics.png")
    args = p.parse_args(argv)
    bad = [k for k in ("updates", "batch", "d_model", "heads", "hidden", "seq_len", "policy_envs", "policy_steps",
                       "jac_states") if getattr(args, k) < 1]
    if bad or not 0 < args.test_fraction < 1 or args.d_model % args.heads or args.lr <= 0:
        p.error(f"bad sizes: {bad or 'test-fraction in (0, 1), heads dividing d-model, lr > 0'}")
    return args


def main(argv=None) -> int:
    args = _parse(argv)
    commit = git_commit(short=True)
    results = {"command": "python -m experiments.dynamics_study " + " ".join(sys.argv[1:] if argv is None else argv),
               "commit": commit, "device": f"{jax.default_backend()} ({jax.device_count()} device(s))",
               "settings": {k: v for k, v in vars(args).items() if k not in ("out", "figure")}, "ks": list(KS),
               "envs": {}}
    for env_name in args.envs:
        try:
            results["envs"][env_name] = study_env(env_name, args)
        except (ValueError, FileNotFoundError) as e:
            print(f"error: {env_name}: {e}", file=sys.stderr)
            return 2
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=1))  # after every env: a partial result survives
    plot(results, Path(args.figure))
    Path(args.out).with_suffix(".md").write_text(f"`{results['command']}` at {commit}\n\n" + table(results))
    print(f"wrote {args.out}, its .md table and {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
