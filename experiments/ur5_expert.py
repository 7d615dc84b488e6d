"""Scripted UR5 experts (inverse kinematics) and their demonstrations for ur5_reach / ur5_grasp.

    python -m experiments.ur5_expert --env ur5_reach [--episodes 50] [--eval-episodes 500] [--seed 0]

Reach expert: a damped least-squares IK step (envs/ur5_kinematics.ik_step) toward fingertip + (target -
fingertip) read from the observation, the error capped at STEP_CAP per step (a steady approach: median arrival
at step ~43 of 100, so the demonstrations cover the motion and not only the arm at rest at its target), a
null-space pull toward the start posture, divided by the env's 0.3 rad action scale and scaled down as a whole
vector if any component exceeds 1; wrist_3 (which cannot move the fingertip) turns with the base.
Grasp expert (ur5_grasp): the same IK toward a waypoint chosen from the observation: above the object (HOVER m
over its top, lower as it aligns: height = DESCENT x horizontal error) -> onto its top, the last APPROACH m in
steps of at most APPROACH_CAP -> straight up to LIFT_Z once attached. Suction (+0.5) goes on
within SUCTION_ON of the top, i.e. during the final approach rather than at the touch: harmless to the expert (it
attaches only on touching), and it gives the suction command a region of states to be learnt from instead of the
one step before contact, where a learnt policy's mean command never switched (Table III, docs/RESULTS.md).

Writes mairl_jax/data/experts/ENV.npz (the project's demonstration format, mairl_jax/data/demos.py; recorded through the
MJX env, the env MAIRL trains on by default on a GPU) and ENV_meta.json: the demos' success rate, the expert's
and uniform random actions' success rates (= mean return: the env's return is its success) over
--eval-episodes fresh episodes on the native engine (MJX on a CPU is too slow for 500), and the command.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry, ur5
from envs import ur5_grasp as g
from envs import ur5_kinematics as kin
from mairl_jax.run.inputs import EXPERTS_DIR

EXPERTS = EXPERTS_DIR
STEP_CAP = 0.012  # m: the largest fingertip error one IK step aims to remove (a slow, steady approach)
APPROACH = 0.06  # m from the object's top (before attaching): the final approach, where the 2-cm touch needs precision
APPROACH_CAP = 0.006  # m: the step cap there: twice the demonstration steps where precision matters
HOVER = 0.06  # m above the object's top
DESCENT = 1.0  # waypoint height over the top per m of horizontal error (capped at HOVER): a 45-degree final
# approach, so that an imitator's small horizontal error still ends in a touch (3.0 made it hover, RESULTS.md)
SUCTION_ON = 0.08  # m from the object's top: suction on (the final approach, from ~HOVER on)
LIFT_Z = 0.2  # m: fingertip height the expert lifts the object to
WRIST_GAIN = 0.7  # fraction of wrist_3's heading error removed per step


def joint_action(q: jax.Array, goal: jax.Array, cap: float | jax.Array = STEP_CAP) -> jax.Array:
    """Action [6] in [-1, 1] moving the fingertip of q [6] toward goal [3] (one IK step capped at cap m)."""
    err = goal - kin.fingertip_pos(q)
    scale = jnp.minimum(1.0, cap / jnp.maximum(jnp.linalg.norm(err), 1e-6))
    a = kin.ik_step(q, kin.fingertip_pos(q) + scale * err, jnp.asarray(ur5.Q_START)) / ur5.MAX_DELTA
    # wrist_3 does not move the fingertip (it spins the cup about its axis): the expert turns it with the base,
    # keeping the cup's heading in the world fixed, so that every joint of the demonstrations varies
    heading = (q[0] - ur5.Q_START[0]) - (q[5] - ur5.Q_START[5])
    a = a.at[5].set(WRIST_GAIN * heading / ur5.MAX_DELTA)
    return a / jnp.maximum(1.0, jnp.max(jnp.abs(a)))


def reach_action(obs: jax.Array) -> jax.Array:
    """The reach expert: obs [15] -> action [6]."""
    q = obs[:6]
    return joint_action(q, kin.fingertip_pos(q) + obs[12:15])


def grasp_waypoint(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(fingertip goal [3], suction on []) of the grasp expert from a ur5_grasp observation [21]."""
    q = obs[:6]
    tip = kin.fingertip_pos(q)
    top = tip + obs[g.OBS_TO_TOP]
    attached = obs[g.OBS_ATTACHED] > 0.5
    horiz = jnp.linalg.norm(obs[g.OBS_TO_TOP][:2])
    # descend as the horizontal error shrinks: HOVER above the top while far, onto the top once aligned
    goal = top + jnp.array([0.0, 0.0, 1.0]) * jnp.minimum(HOVER, DESCENT * horiz)
    goal = jnp.where(attached, jnp.array([tip[0], tip[1], LIFT_Z]), goal)
    suction = jnp.logical_or(attached, jnp.linalg.norm(obs[g.OBS_TO_TOP]) < SUCTION_ON)
    return goal, suction


def grasp_action(obs: jax.Array) -> jax.Array:
    """The grasp expert: obs [21] -> action [7] (joints, then suction +0.5 on / -0.5 off)."""
    goal, suction = grasp_waypoint(obs)
    near = jnp.logical_and(jnp.linalg.norm(obs[g.OBS_TO_TOP]) < APPROACH, obs[g.OBS_ATTACHED] < 0.5)
    joints = joint_action(obs[:6], goal, jnp.where(near, APPROACH_CAP, STEP_CAP))
    # +-0.5: the env only reads the sign; interior values keep a tanh-squashed policy able to match them
    return jnp.concatenate([joints, jnp.where(suction, 0.5, -0.5)[None]])


def act_fn(env_name: str):
    """act_fn(obs [E, do], key) -> expert action [E, da] for mairl_jax.run.evaluate.episode_returns."""
    single = reach_action if env_name == "ur5_reach" else grasp_action
    return lambda obs, key: jax.vmap(single)(obs)


def noisy(act, noise: float, joints: int = 6):
    """act_fn plus N(0, noise^2) on the joint components, clipped to [-1, 1] (the suction sign is kept)."""
    def fn(obs, key):
        a = act(obs, key)
        eps = noise * jax.random.normal(key, a.shape).at[..., joints:].set(0.0)
        return jnp.clip(a + eps, -1.0, 1.0)
    return fn


def record(env, key: jax.Array, episodes: int, noise: float = 0.0):
    """Expert episodes through env.step: (obs [E, L+1, do], act [E, L, da], rew [E, L]) numpy; noise: std of
    Gaussian noise on the joint actions (0: the deterministic expert)."""
    act = act_fn(env.spec.name) if noise == 0 else noisy(act_fn(env.spec.name), noise)

    def run(key):
        states = jax.vmap(env.reset)(jax.random.split(key, episodes))

        def step(s, k):
            a = act(s.obs, k)
            s2, out = jax.vmap(env.step)(s, a)
            return s2, (a, out.next_obs, out.reward)

        _, (a, nxt, r) = jax.lax.scan(step, states, jax.random.split(key, env.spec.episode_length))
        return states.obs, a, nxt, r

    obs0, a, nxt, r = (np.asarray(x) for x in jax.jit(run)(key))
    obs = np.concatenate([obs0[None], nxt], axis=0)
    return obs.transpose(1, 0, 2), a.transpose(1, 0, 2), r.T


def success_rate(env, key: jax.Array, episodes: int, act=None) -> float:
    """Mean return (= success rate) of the expert (or of `act`) over `episodes` fresh episodes."""
    from mairl_jax.run import evaluate

    act = act_fn(env.spec.name) if act is None else act
    return float(jnp.mean(jax.jit(lambda k: evaluate.episode_returns(env, act, k, episodes))(key)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=ur5.NAMES, default="ur5_reach")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--eval-episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default=str(EXPERTS))
    p.add_argument("--noise", type=float, default=0.0, help="std of action noise on the joints while recording "
                   "(writes ENV_noisy.npz / ENV_noisy_meta.json)")
    p.add_argument("--backend", choices=("mjx", "native"), default="mjx", help="env the demos are recorded on")
    args = p.parse_args(argv)
    from mairl_jax import data
    from mairl_jax.run import evaluate

    t0 = time.time()
    native = registry.make(args.env, backend="native")
    demo_env = native if args.backend == "native" else registry.make(args.env, backend="mjx")
    key = jax.random.PRNGKey(args.seed)
    obs, act, rew = record(demo_env, key, args.episodes, args.noise)
    demos = data.from_episodes(args.env, [(obs[i], act[i], rew[i], False) for i in range(args.episodes)])
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = args.env + ("_noisy" if args.noise else "")
    data.save(out / f"{stem}.npz", demos)
    k_eval = jax.random.fold_in(key, 1)
    rand = success_rate(native, k_eval, args.eval_episodes, evaluate.random_act_fn(native.spec))
    meta = {
        "env": args.env, "expert": "scripted IK (experiments/ur5_expert.py)", "episodes": args.episodes,
        "demo_success": float(rew.sum(1).mean()), "demo_backend": args.backend, "demo_noise": args.noise,
        "expert_return": {"mean": success_rate(native, k_eval, args.eval_episodes), "episodes": args.eval_episodes,
                          "backend": "native"},
        "random_return": {"mean": rand, "episodes": args.eval_episodes, "backend": "native"},
        "command": "python -m experiments.ur5_expert " + " ".join(argv if argv is not None else sys.argv[1:]),
        "wall_s": round(time.time() - t0, 1),
    }
    (out / f"{stem}_meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(json.dumps(meta, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
