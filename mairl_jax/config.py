"""Frozen configuration dataclasses. Parsed by tyro in cli.py; never mutated after parsing.

Presets (`paper`, `tiny`, `cpu`) give the defaults for an env; any field can then be overridden on the
command line (`--train.horizon 20`, `--disc.lr 3e-4`).
"""
from __future__ import annotations

import dataclasses
from typing import Literal, Optional


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    hidden: int = 32
    """Hidden units per layer of the policy MLP."""
    depth: int = 2
    """Hidden layers of the policy MLP."""
    lr: float = 3e-4
    """Adam learning rate of the policy."""
    lr_decay: Literal["none", "linear"] = "none"
    """MAIRL / MGAIL: `linear` decays the policy's learning rate linearly to 0 over the policy updates of
    train.iterations (so a run's last policies differ little; set train.iterations to what the budget holds)."""
    updates_per_iter: int = 1
    """Pathwise policy updates per iteration, each on its own 1/U share of the N envs' segments (N % U == 0)."""
    action_bound: Literal["auto", "clip", "tanh", "none"] = "clip"
    """Continuous envs: how actions meet the env's [-1, 1] box. `clip`: a = clip(mu + sigma eps) with the
    censored-Gaussian log-prob (the tail mass at a bound), so expert actions AT the bound get a real probability;
    `tanh`: tanh-squashed Gaussian (log pi of an expert action at +-1 is about -60 per component);
    `none`: plain Gaussian, actions beyond the box are passed on (the env clips); `auto`: per dimension, `clip`
    where some expert action lies at the bound, `tanh` where all are interior (policy.expert_at_bound)."""
    entropy_estimator: Literal["closed_form", "pathwise"] = "closed_form"
    """Continuous envs, clipped dimensions (action_bound `clip`, or `auto` where it clips): the term of the pathwise
    objective's -alpha log pi. `closed_form`: the censored Gaussian's entropy H(mu(s), sigma(s)) at the replayed
    state (E[-log pi] exactly, with an unbiased gradient; policy.censored_entropy); `pathwise`: the sample's
    -log pi, whose pathwise derivative misses the jump of log pi at the bound (biased; what runs before the field
    used). tanh / none / Bernoulli dimensions and D's logit always use the sample log pi."""
    mean_frame: Literal["expert", "none"] = "none"
    """Continuous envs: `expert` puts the Gaussian mean in the expert's action frame, mu = c + s * m(obs) with c,
    s the expert's action mean and std (fixed at init), so an Adam step moves the mean in units of the expert's
    spread, not of the action box (a slow expert's actions are 1-5 % of the box: UR5); `none`: mu = m(obs). The
    continuous presets use `expert`; `none` is what configs saved before the field load as."""
    init_log_std: float = 0.0
    """Initial log standard deviation of the Gaussian policy."""
    min_log_std: float = -5.0
    """Lower clip of the log standard deviation."""
    max_log_std: float = 1.0
    """Upper clip of the log standard deviation."""
    gumbel_tau: float = 1.0
    """Discrete envs, and binary action dimensions: temperature of the straight-through estimator."""
    binary_actions: Literal["env", "none"] = "none"
    """Continuous envs: `env` makes the dimensions the env reads as on / off (EnvSpec.binary_actions, e.g.
    ur5_grasp's suction) Bernoulli actions a in {-1, +1} with a straight-through logistic sample: one probability
    of "on" per state, and D sees the same two values from expert and policy (with a Gaussian, a continuous value
    whose magnitude the env ignores); `none`: a Gaussian on every dimension. The continuous presets use `env`; `none` is what configs saved
    before the field load as."""
    bc_batch: int = 512
    """BC, policy.bc_weight and the expert term: expert transitions per gradient step (not disc.batch)."""
    bc_weight: float = 0.0
    """MAIRL / MGAIL (model / imagined gradients): lambda of a behavioural-cloning term in the policy loss,
    -J + lambda * T * NLL(expert actions | expert states) on bc_batch expert transitions per update, so lambda
    weighs an expert action's log-likelihood like one step's reward (0 = off, the paper's pure MAIRL)."""
    imagined_updates: int = 0
    """MAIRL / MGAIL (model mode): extra pathwise updates per iteration on imagined segments, each unrolled
    train.imagined_horizon steps inside F from imagined_batch start states drawn from the replay buffer, with
    fresh noise: no simulator steps, so the update-to-data ratio rises without waiting on the env (MBPO /
    Dreamer-style; 0 = off, the paper)."""
    imagined_batch: int = 512
    """Start states per imagined update (policy.imagined_updates)."""
    expert_term_weight: float = 0.0
    """MAIRL: weight w of the generator's side of AIRL's game on EXPERT transitions,
    -J + w * T * mean softplus(f - log pi(a_E | s_E)) on bc_batch expert transitions per update (= -log(1 - D_E),
    the non-saturating form). D's logit contains log pi, so D can tell a confident policy from a deterministic
    expert by pi(a_E) alone, which J (policy samples only) never raises; this term does, weighted by D_E.
    1 = the game's own weight (one step's reward), MAIRL's default on continuous envs (preset_config);
    0 = off, the paper's MAIRL (and the GridWorld default)."""


@dataclasses.dataclass(frozen=True)
class DiscConfig:
    hidden: int = 32
    """Hidden units per layer of the g and h networks."""
    depth: int = 2
    """Hidden layers of the g and h networks."""
    lr: float = 1e-3
    """Adam learning rate of the discriminator."""
    updates_per_iter: int = 1
    """K_D: discriminator minibatch updates per iteration."""
    batch: int = 512
    """B: policy and expert transitions per discriminator minibatch (B of each)."""
    ema: float = 0.05
    """Rate of the exponential moving average of D's parameters that defines the REPORTED reward (1 = no averaging).
    The policy always trains against the current D; the average only smooths the equilibrium noise of D."""
    lr_decay: Literal["none", "linear"] = "none"
    """MAIRL / MGAIL: `linear` decays D's learning rate linearly to 0 over the D updates of train.iterations (the
    reward stops moving as the run ends)."""
    recent_iters: int = 1
    """Policy transitions for D come from the newest this-many iterations of the buffer (0 = all of it)."""
    max_accuracy: float = 1.0
    """Skip a D minibatch update while D's accuracy on that minibatch (mean of the expert and policy sides, before
    the step) is above this, so D cannot run away from the policy (1 = never skip)."""
    gail_reward: Literal["softplus", "logit"] = "softplus"
    """GAIL / MGAIL generator reward: -log(1 - D) = softplus(l) (GAIL's), or the logit l = log D - log(1 - D)."""


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    kind: Literal["attention", "mlp", "gru"] = "attention"
    """Forward model F: attention over state/action tokens (MAIRL), or the MLP / GRU baselines."""
    d_model: int = 64
    """Attention: token width."""
    heads: int = 4
    """Attention: heads (d_k = d_v = d_model / heads)."""
    embedding: Literal["affine", "mlp"] = "affine"
    """Attention: `affine` = one affine token embedding per token kind, projected by the attention's own Q/K/V
    matrices, one-layer decoder; `mlp` = the paper's separate two-layer Q, K, V embeddings and two-layer decoder
    (docs/RESULTS.md, Dynamics models, compares the two)."""
    hidden: int = 32
    """MLP / GRU / token-decoder hidden width."""
    lr: float = 1e-4
    """Adam learning rate of F."""
    loss: Literal["nll", "mse"] = "nll"
    """Continuous envs: Gaussian NLL with a learned state-independent log sigma, or MSE."""
    updates_per_iter: int = 1
    """K_F: model minibatch updates per iteration."""
    batch: int = 512
    """Transitions per model minibatch."""
    seq_len: int = 8
    """GRU only: length of the training sequences (hidden state carried, reset at episode ends)."""


@dataclasses.dataclass(frozen=True)
class CriticConfig:
    kind: Literal["none", "td_lambda"] = "none"
    """MAIRL / MGAIL (model / imagined gradients), not in the paper: `td_lambda` adds gamma * V(s_hat) at the end of
    each pathwise segment (and of the rollout, and at time limits), V a value of r_hat trained on each iteration's
    rollout by TD(lambda) targets, so an action is credited beyond the cut of the state gradient (SHAC-style);
    the gradient reaches V's input through F. `none`: the paper's truncated pathwise objective."""
    hidden: int = 64
    """Hidden units per layer of V."""
    depth: int = 2
    """Hidden layers of V."""
    lr: float = 1e-3
    """Adam learning rate of V."""
    lam: float = 0.95
    """lambda of the TD(lambda) targets (0: one-step targets; 1: discounted returns bootstrapped at the ends)."""
    updates_per_iter: int = 5
    """Full-batch Adam steps of V per iteration on that iteration's rollout (targets computed once)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    num_envs: int = 64
    """N: parallel environments."""
    horizon: int = 100
    """T: steps per iteration and per pathwise-gradient segment."""
    iterations: int = 300
    """Training iterations (each collects N*T env steps)."""
    warmup_iters: int = 10
    """Iterations that train only D and F before the first policy update."""
    gamma: float = 0.99
    """Discount, used in the policy objective and in the AIRL shaping term."""
    entropy_weight: float = 0.1
    """alpha: the policy maximises f - alpha * log pi (alpha = 1 is the AIRL optimum)."""
    gradient: Literal["model", "imagined", "sim"] = "model"
    """Pathwise gradient: model Jacobians on real values, rollouts inside F, or through the simulator."""
    truncation: int = 0
    """Cut the state gradient every k steps (0 = never inside a segment)."""
    discount_restart: Literal["episode", "block"] = "episode"
    """Where the pathwise objective's discount gamma^k restarts at k = 0: `episode`, at episode starts only (a
    100-step window of 10-step blocks weighs its last block gamma^90); `block`, also at every truncation cut (each
    block weighs its first step 1, as the authors' code). model / imagined / sim modes."""
    imagined_horizon: int = 10
    """H of the `imagined` mode."""
    norm_floor: Literal["exploration", "none"] = "exploration"
    """Continuous envs: `exploration` floors the expert's per-dimension stds (of obs, actions, state changes) by
    a quarter of those of num_envs x horizon uniform-random-action transitions drawn at init (normalizer.py: a slow
    expert's tiny stds put exploring transitions tens of stds out); `none`: expert statistics only (the old
    default)."""
    grad_clip: float = 10.0
    """Global-norm clip of the policy gradient."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity in transitions (rounded down to a multiple of num_envs)."""
    float64: bool = False
    """Enable jax_enable_x64 for the process (sim-mode gradients over long horizons overflow in float32).
    Env computations become float64; the buffer and network parameters stay float32. Not yet measured on MJX."""
    max_nonfinite: int = 20
    """Halt after this many consecutive non-finite policy updates."""
    max_minutes: float = 0.0
    """Wall-clock budget of the training loop (compile included): stop at the first chunk boundary past it and
    finalize as usual, with the iterations done so far (0 = no budget)."""
    iters_per_chunk: int = 10
    """Iterations fused into one jitted chunk; logging and checkpoints happen between chunks."""
    checkpoint_every: int = 5
    """Chunks between checkpoints (a final one is always written)."""
    eval_episodes: int = 100
    """Evaluation episodes per evaluation (final evaluation and learning curve)."""
    eval_every: int = 1
    """Chunks between learning-curve evaluations (each scores the sampled and the mean action in one program);
    the last chunk and the final evaluation always run. An evaluation is episode_length sequential env steps."""
    keep_checkpoints: int = 3
    """Most recent checkpoints kept (plus the best by evaluation return)."""


# Fields removed from Config, each with the value every run made before its removal had unless a flag set it
# (docs/DESIGN.md, Settings): a saved config.json holding one at that value loads and resumes as before.
RETIRED = {"policy.bc_init_steps": 0, "disc.grad_penalty": 0.0, "disc.input_noise": 0.0, "train.gate": 0.0,
           "train.fault_nan_grad_from": -1}


@dataclasses.dataclass(frozen=True)
class Config:
    env: str = "gridworld"
    """Environment name (gridworld, halfcheetah, ant)."""
    algo: str = "mairl"
    """Algorithm: a name registered in mairl_jax/algos.py (`Algorithms (--algo)` above lists them)."""
    seed: int = 0
    """Training seed: the run depends on it alone."""
    reward_input: Literal["s", "s,a"] = "s"
    """Inputs of the learned reward g: state only (transfers) or state-action."""
    preset: Literal["paper", "ours", "cpu", "gpu", "tiny"] = "paper"
    """Defaults: `paper` the paper's MAIRL and configuration; `ours` the paper's sizes with our measured additions
    (variants.DEVIATIONS); `cpu` / `gpu` ours sized for a 2-core CPU / an accelerator; `tiny` a CI-sized one.
    Unset: `cpu` or `gpu` by the device for continuous envs, `paper` for GridWorld."""
    run_dir: Optional[str] = None
    """Run directory (config.json, metrics.jsonl, checkpoints/, plots, summary.json). Default runs/<env>-<algo>-s<seed>."""
    demos: Optional[str] = None
    """Expert demonstrations (npz). GridWorld generates them when unset; MuJoCo uses mairl_jax/data/experts/<env>.npz."""
    demo_episodes: int = 1000
    """GridWorld: expert episodes to generate (or the most episodes to use from a file)."""
    demo_steps: int = 20
    """GridWorld: steps per generated episode (and the env's episode length)."""
    demo_seed: int = 0
    """GridWorld: seed of the generated demonstrations."""
    reward_map: Optional[str] = None
    """GridWorld: a .npy file with a 5x5 reward map (default: the shipped map)."""
    backend: str = "auto"
    """Brax envs: physics backend (mjx, native, generalized, positional, spring). `auto`: MuJoCo's C engine
    (`native`, 10-50x faster on a CPU) when the run needs no gradient through the simulator and JAX runs on a CPU;
    MJX otherwise (GPU, or the `sim` gradient mode)."""
    force_new: bool = False
    """Start over in an existing run directory made with another config (deletes its checkpoints)."""
    policy: PolicyConfig = PolicyConfig()
    disc: DiscConfig = DiscConfig()
    dynamics: DynamicsConfig = DynamicsConfig()
    critic: CriticConfig = CriticConfig()
    train: TrainConfig = TrainConfig()


def env_family(env: str) -> str:
    """The preset family `env` registers (envs.registry.EnvInfo.family: 'gridworld' or 'continuous'); 'continuous'
    for an unknown name, which validate.check_config then refuses with the list of envs."""
    from envs import registry

    try:
        return registry.info(env).family
    except ValueError:
        return "continuous"


def preset_config(env: str, preset: str, **top) -> Config:
    """Default Config for an env and preset (by the env's family); `top` sets top-level fields (env, algo, ...)."""
    if env_family(env) == "gridworld":
        train = TrainConfig(
            num_envs=64, horizon=20, iterations=300, warmup_iters=10, gamma=0.9, buffer_size=64 * 20 * 50,
            eval_episodes=1000, iters_per_chunk=10, checkpoint_every=5,
            # alpha = 1: the expert is soft-optimal at temperature 1, so this is AIRL's optimum. With the
            # paper's 0.1 the policy overshoots the expert's return and g drifts from the true reward.
            entropy_weight=1.0,
        )
        dyn = DynamicsConfig(lr=1e-3, updates_per_iter=2)
        disc = DiscConfig(updates_per_iter=5, ema=0.02)
        pol = PolicyConfig(lr=1e-3)
        if preset == "tiny":
            pol = dataclasses.replace(pol, lr=3e-3)
            train = dataclasses.replace(train, num_envs=16, iterations=120, warmup_iters=5, iters_per_chunk=20,
                                        eval_episodes=200, buffer_size=16 * 20 * 50)
            disc = dataclasses.replace(disc, batch=128)
            dyn = dataclasses.replace(dyn, batch=128, d_model=32, lr=3e-3, updates_per_iter=4)
        return Config(env=env, preset=preset, policy=pol, disc=disc, dynamics=dyn, train=train, **top)
    return _continuous_preset(env, preset, top)


# Continuous control. `paper`: the paper's MAIRL and sizes, nothing of ours (N 256, T 100, B 512, 1M buffer,
# alpha 0.1, one F / D / policy update per iteration) plus the authors' code's 10-step gradient segments with
# the discount restarted in each. `ours`: the paper's sizes with every addition of ours that measured better
# (variants.DEVIATIONS lists them, docs/DESIGN.md their effects). `cpu` / `gpu`: ours sized for a 2-core CPU /
# a latency-bound accelerator (docs/DESIGN.md, cost model). `tiny`: ours at CI size.
def _continuous_preset(env: str, preset: str, top: dict) -> Config:
    paper_train = TrainConfig(num_envs=256, horizon=100, iterations=1000, warmup_iters=10, gamma=0.99,
                              truncation=10, buffer_size=1_000_000, eval_episodes=100, iters_per_chunk=50,
                              checkpoint_every=2, entropy_weight=0.1, norm_floor="none", discount_restart="block")
    if preset == "paper":
        return Config(env=env, preset=preset, train=paper_train, demo_episodes=50, demo_steps=1000,
                      policy=PolicyConfig(entropy_estimator="closed_form"), **top)
    # Ours, measured on pointmass (experiments/ablate.py): alpha = 1 (AIRL's optimum; 0.1 let the policy
    # collapse onto D's errors), 4 pathwise updates per iteration at lr 1e-3, K_F = 10 (one F update per
    # iteration leaves F's Jacobians useless for hundreds of iterations), K_D = 2, the exploration floor of the
    # normaliser, the expert action frame and the expert term (MAIRL only; the baselines' D has no log pi or
    # they are not pathwise).
    train = dataclasses.replace(paper_train, entropy_weight=1.0, norm_floor="exploration", discount_restart="episode")
    expert_term = 1.0 if top.get("algo", "mairl") == "mairl" else 0.0
    policy = PolicyConfig(lr=1e-3, updates_per_iter=4, mean_frame="expert", action_bound="auto", binary_actions="env",
                          expert_term_weight=expert_term, entropy_estimator="closed_form")
    cfg = Config(env=env, preset=preset, train=train, demo_episodes=50, demo_steps=1000, policy=policy,
                 dynamics=DynamicsConfig(lr=3e-4, updates_per_iter=10), disc=DiscConfig(updates_per_iter=2), **top)
    if preset == "cpu":  # K_F = 5: the 2-core CPU's largest cost (docs/DESIGN.md, cost model)
        return dataclasses.replace(cfg, train=dataclasses.replace(
            train, num_envs=16, horizon=50, iterations=3000, buffer_size=200_000, eval_episodes=10, iters_per_chunk=20),
            dynamics=dataclasses.replace(cfg.dynamics, updates_per_iter=5))
    if preset == "gpu":
        return gpu_sized(cfg)
    if preset == "tiny":
        return dataclasses.replace(
            cfg,
            train=dataclasses.replace(train, num_envs=4, horizon=8, iterations=4, warmup_iters=2, buffer_size=4096,
                                      eval_episodes=2, iters_per_chunk=2, checkpoint_every=1),
            disc=dataclasses.replace(cfg.disc, batch=32, updates_per_iter=1),
            dynamics=dataclasses.replace(cfg.dynamics, batch=32, d_model=16, updates_per_iter=1),
        )
    return cfg


# The accelerator sizes (docs/DESIGN.md, "Cost model"): one batched MJX step costs about the same for 256 or
# 2,048 envs, so an iteration is T sequential steps whatever N is. Hence many envs and one 10-step gradient
# segment per iteration (T = the truncation), and more learning per iteration from the larger batch: U pathwise
# updates on disjoint env shares, more and larger D / F minibatches. Learning-curve evaluations (1000
# sequential steps each) run every few chunks; the final evaluation is the full one.
GPU_SIZES = dict(num_envs=2048, horizon=10, policy_updates=16, disc_updates=4, dyn_updates=20, batch=2048,
                 iterations=3000, iters_per_chunk=10, eval_every=20, checkpoint_every=10, buffer_size=512_000)


def gpu_sized(cfg: Config, sizes: dict = GPU_SIZES) -> Config:
    """cfg (ours) at the accelerator sizes of `sizes` (GPU_SIZES)."""
    s = sizes
    train = dataclasses.replace(cfg.train, num_envs=s["num_envs"], horizon=s["horizon"], truncation=s["horizon"],
                                iterations=s["iterations"], iters_per_chunk=s["iters_per_chunk"],
                                checkpoint_every=s["checkpoint_every"], buffer_size=s["buffer_size"],
                                eval_every=s["eval_every"])
    return dataclasses.replace(
        cfg, train=train, policy=dataclasses.replace(cfg.policy, updates_per_iter=s["policy_updates"]),
        disc=dataclasses.replace(cfg.disc, updates_per_iter=s["disc_updates"], batch=s["batch"]),
        dynamics=dataclasses.replace(cfg.dynamics, updates_per_iter=s["dyn_updates"], batch=s["batch"]))


def to_dict(cfg: Config) -> dict:
    """JSON-ready nested dict of a Config."""
    return dataclasses.asdict(cfg)


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested dicts (to_dict's) to {'a.b': value}, the dotted field names; an empty dict stays a value of its own."""
    flat = {}
    for key, value in d.items():
        if isinstance(value, dict) and value:
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def from_dict(d: dict) -> Config:
    """Inverse of to_dict; RETIRED fields are dropped (a saved run that set one loads without it)."""
    sections = {"policy": PolicyConfig, "disc": DiscConfig, "dynamics": DynamicsConfig, "critic": CriticConfig,
                "train": TrainConfig}
    current = lambda k, v: {f: x for f, x in v.items() if f"{k}.{f}" not in RETIRED}
    kw = {k: (sections[k](**current(k, v)) if k in sections else v) for k, v in d.items()}
    return Config(**kw)
