"""How a trained UR5 policy fails: final and closest fingertip distances, success vs ever-within-reach.

    python -m experiments.ur5_failures RUN_DIR [--env ur5_reach|ur5_grasp] [--episodes 200] [--seed 5] \
        [--out FILE.json]

The run's policy (mairl_jax.reuse.actor; RUN_DIR `expert`: the scripted expert of experiments/ur5_expert.py) acts in
`episodes` fresh episodes of the env on MuJoCo's C engine (`registry.make(env, backend="native")`, its own
100-step episodes), once with its mean action (`mode`) and once with sampled actions (`sample`). Per step the
distance |obs[12:15]| is recorded: ur5_reach's target - fingertip, ur5_grasp's object top - fingertip.

Success is the env's own: both envs pay their `metrics['success']` indicator as the true reward of the last
step (ur5_reach: fingertip within 5 cm of the target; ur5_grasp: object lifted >= 5 cm), so an episode
succeeded iff its last-step reward is positive. Reported per action mode (`distance_stats`): the success rate,
percentiles 50/75/90 of the final distance, the fraction of episodes that come within 5 cm at ANY step, and,
for the failed episodes, percentiles 10/50/90 of their closest distance and their median distance after 25, 50,
75 and 99 % of the episode's steps. On ur5_grasp also the suction side (`suction_stats`): how many episodes
attached the object, how many touched it (within the 2-cm attach radius) without ever attaching, and how many
failed episodes had the suction on at their closest approach. --env defaults to the env of RUN_DIR/config.json.
Prints a table; --out also writes it as JSON with the run dir, env, episodes, seed, checkpoint iteration, commit
and device.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ENVS = ("ur5_reach", "ur5_grasp")
RADIUS = 0.05  # m: "within reach" (ur5_reach's success radius, envs/ur5.SUCCESS_RADIUS)
FINAL_PCT = (50, 75, 90)
CLOSEST_PCT = (10, 50, 90)
AT_PERCENT = (25, 50, 75, 99)
OBS_DIST = slice(12, 15)  # target (reach) / object top (grasp) minus fingertip in both envs' observations
OBS_SUCTION, OBS_ATTACHED = 16, 17  # ur5_grasp only (envs/ur5_grasp.py)
TOUCH = 0.02  # m: ur5_grasp's attach radius (envs/ur5_grasp.TOUCH)


class InputError(ValueError):
    """Bad command-line input: a one-line message starting with 'error:' (exit code 2)."""


# --- pure computations ---------------------------------------------------------------------------------------
def percentiles(x: np.ndarray, pcts) -> dict:
    """{str(p): p-th percentile of x [n] (linear interpolation)} for p in pcts; values None if x is empty."""
    x = np.asarray(x, np.float64)
    return {str(p): (float(np.percentile(x, p)) if x.size else None) for p in pcts}


def step_index(percent: float, steps: int) -> int:
    """Row of dist [steps, N] holding the distance after `percent` % of the episode's steps (at least 1 step)."""
    return max(1, math.ceil(percent * steps / 100 - 1e-9)) - 1


def distance_stats(dist: np.ndarray, success: np.ndarray, radius: float = RADIUS, at_percent=AT_PERCENT) -> dict:
    """Summary of one batch of episodes.

    dist: [T, N] distance after each of the T steps of N episodes (row t: after step t + 1).
    success: [N] bool, the env's success of each episode.
    Returns {episodes, success_rate, final_pct {p: m}, ever_within (fraction with min_t dist < radius),
    failures {n, closest_pct {p: m}, median_at {percent: m}}} (failure values None when none failed).
    """
    dist, success = np.asarray(dist, np.float64), np.asarray(success, bool)
    if dist.ndim != 2 or success.shape != dist.shape[1:]:
        raise ValueError(f"dist must be [T, N] and success [N], got {dist.shape} and {success.shape}")
    closest, fail = dist.min(axis=0), ~success
    rows = {str(p): step_index(p, dist.shape[0]) for p in at_percent}
    median_at = {p: (float(np.median(dist[i, fail])) if fail.any() else None) for p, i in rows.items()}
    return {"episodes": int(success.size), "success_rate": float(success.mean()),
            "final_pct": percentiles(dist[-1], FINAL_PCT), "ever_within": float((closest < radius).mean()),
            "failures": {"n": int(fail.sum()), "closest_pct": percentiles(closest[fail], CLOSEST_PCT),
                         "median_at": median_at}}


def suction_stats(dist: np.ndarray, suction: np.ndarray, attached: np.ndarray, success: np.ndarray,
                  touch: float = TOUCH) -> dict:
    """The grasp side of one batch: dist / suction / attached [T, N] after each step (suction, attached 0 / 1),
    success [N]. Returns {attached (fraction ever attached), touched_never_attached (closest < touch, never
    attached), failed_suction_on_at_closest (fraction of the failed episodes; None when none failed)}."""
    dist, success = np.asarray(dist, np.float64), np.asarray(success, bool)
    ever = np.asarray(attached).max(axis=0) > 0.5
    closest_step = dist.argmin(axis=0)
    on_at_closest = np.asarray(suction)[closest_step, np.arange(dist.shape[1])] > 0.5
    fail = ~success
    return {"attached": float(ever.mean()), "touched_never_attached": float(((dist.min(0) < touch) & ~ever).mean()),
            "failed_suction_on_at_closest": float(on_at_closest[fail].mean()) if fail.any() else None}


def format_table(results: dict) -> str:
    """A short text table of {mode name: distance_stats(...)}."""
    fmt = lambda v: "   -  " if v is None else f"{v:6.3f}"
    head = ("actions  success  ever<5cm  final p50/p75/p90      | failed  closest p10/p50/p90    "
            "| median dist at " + "/".join(f"{p}%" for p in AT_PERCENT))
    lines = [head]
    for name, s in results.items():
        f = s["failures"]
        lines.append(f"{name:8s} {s['success_rate']:7.3f}  {s['ever_within']:8.3f}  "
                     + " ".join(fmt(v) for v in s["final_pct"].values()) + f"  | {f['n']:6d}  "
                     + " ".join(fmt(v) for v in f["closest_pct"].values()) + "  | "
                     + " ".join(fmt(v) for v in f["median_at"].values()))
    for name, s in results.items():
        if "suction" in s:
            g = s["suction"]
            lines.append(f"{name:8s} attached {g['attached']:.3f}  touched, never attached "
                         f"{g['touched_never_attached']:.3f}  failed with suction on at closest "
                         + fmt(g["failed_suction_on_at_closest"]).strip())
    return "\n".join(lines)


# --- rollouts ------------------------------------------------------------------------------------------------
def rollout(env, act, key, episodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dist [T, N], success [N] bool, obs [T, N, do] after each step) of N = `episodes` fresh episodes of
    T = env.spec.episode_length steps.

    act(obs [N, do], key) -> action [N, da]; the step-t key is fold_in(k1, t) of (k0, k1) = split(key), the
    resets use split(k0, N). success: the last step's true reward > 0 (the env's metrics['success'] there)."""
    import jax
    import jax.numpy as jnp

    def run(key):
        k0, k1 = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(k0, episodes))

        def step(s, t):
            s2, out = jax.vmap(env.step)(s, act(s.obs, jax.random.fold_in(k1, t)))
            return s2, (jnp.linalg.norm(out.next_obs[:, OBS_DIST], axis=-1), out.reward, out.next_obs)

        return jax.lax.scan(step, states, jnp.arange(env.spec.episode_length))[1]

    dist, reward, obs = jax.device_get(jax.jit(run)(key))
    return np.asarray(dist), np.asarray(reward[-1]) > 0, np.asarray(obs)


def policy_acts(run_dir: str, env_name: str) -> tuple[dict, int | None]:
    """({'mode': act, 'sample': act} with act(obs [N, do], key) -> [N, da], checkpoint iteration or None).

    Raises InputError for a run dir that cannot be opened (mairl_jax.reuse.saved_run.RunDirError's one line)."""
    if run_dir == "expert":  # the scripted controller: deterministic, one mode
        from experiments import ur5_expert

        return {"mode": ur5_expert.act_fn(env_name)}, None
    from mairl_jax.reuse import actor
    from mairl_jax.reuse.saved_run import RunDirError, open_run

    try:
        run = open_run(run_dir)
    except RunDirError as err:
        raise InputError(str(err)) from None
    pi = actor.from_run(run)
    return {"mode": lambda obs, key: pi.mode(obs), "sample": pi.act}, run.step


def resolve_env(run_dir: str, env: str | None) -> str:
    """The env to evaluate: --env, else RUN_DIR/config.json's env, else ur5_reach; InputError if RUN_DIR is
    missing, its config names another env than --env, or the env is no UR5 env."""
    if run_dir == "expert":
        return env or ENVS[0]
    path = Path(run_dir)
    if not path.is_dir():
        raise InputError(f"error: {run_dir}: no such run directory")
    trained = None
    if (path / "config.json").is_file():
        try:
            trained = json.loads((path / "config.json").read_text()).get("env")
        except (ValueError, AttributeError) as err:
            raise InputError(f"error: cannot read {path / 'config.json'}: {err}") from None
    if env and trained and env != trained:
        raise InputError(f"error: {run_dir} was trained on {trained}, not {env}")
    env = env or trained or ENVS[0]
    if env not in ENVS:
        raise InputError(f"error: {run_dir} is a {env} run; this analysis is for {' / '.join(ENVS)}")
    return env


# --- command line --------------------------------------------------------------------------------------------
def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", help="a run directory (or `expert`: the scripted expert)")
    p.add_argument("--env", choices=ENVS, default=None, help="default: the env of RUN_DIR/config.json")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--out", default=None, help="write the results as JSON to this file")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    return args


def analyse(args: argparse.Namespace) -> dict:
    """The JSON record of one analysis (see the module docstring); InputError on bad input."""
    import jax

    from envs import registry
    from experiments import provenance

    env_name = resolve_env(args.run_dir, args.env)
    acts, step = policy_acts(args.run_dir, env_name)
    env = registry.make(env_name, backend="native")
    results = {}
    for name, act in acts.items():
        dist, success, obs = rollout(env, act, jax.random.PRNGKey(args.seed), args.episodes)
        results[name] = distance_stats(dist, success)
        if env_name == "ur5_grasp":
            results[name]["suction"] = suction_stats(dist, obs[..., OBS_SUCTION], obs[..., OBS_ATTACHED], success)
    return {"run_dir": str(args.run_dir), "env": env_name, "episodes": args.episodes, "seed": args.seed,
            "checkpoint_iteration": step, "episode_length": env.spec.episode_length, "radius": RADIUS,
            "results": results, "commit": provenance.git_commit(), "device": provenance.device()}


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        record = analyse(args)
    except InputError as err:
        print(err, file=sys.stderr)
        return 2
    print(f"{record['run_dir']} ({record['env']}, checkpoint {record['checkpoint_iteration']}, "
          f"{record['episodes']} episodes, seed {record['seed']}, commit {record['commit'][:10]})")
    print(format_table(record["results"]))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
