"""rollout_ENV_TAG_success.html / rollout_ENV_TAG_failure.html: a trained UR5 policy's successful and failed episodes.

    python -m experiments.ur5_rollouts RUN_DIR|expert OUT_DIR [--env ur5_reach] [--tag mairl] [--episodes 64]

The run's policy (mairl_jax.reuse.actor.load; RUN_DIR `expert`: the scripted expert) acts with its mean action in
`episodes` test episodes (seed 123); the first episode that succeeds and the first that fails are rendered
with brax's html viewer (envs/brax_envs.py; the target / object marker bodies are placed by the env). A missing
kind is reported, not invented.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from envs import registry


def record(env, act, key: jax.Array, episodes: int):
    """(states stacked [L, E, ...], rewards [L, E]) of `episodes` fresh episodes under act(obs [E, do])."""
    def run(key):
        states = jax.vmap(env.reset)(jax.random.split(key, episodes))

        def step(s, _):
            s2, out = jax.vmap(env.step)(s, act(s.obs))
            # the pre-reset state of the last step is the one to show: keep the stepped state (t == 0 after reset)
            return s2, (s2, out.reward)

        return jax.lax.scan(step, states, None, length=env.spec.episode_length)[1]

    return jax.jit(run)(key)


def write(run_dir, out_dir, env_name: str, tag: str = "mairl", episodes: int = 64) -> str:
    """Writes the two html files into out_dir; returns a one-line report."""
    from envs.brax_envs import save_html

    if run_dir == "expert":  # the scripted controller (experiments/ur5_expert.py)
        from experiments import ur5_expert

        act = lambda obs, f=ur5_expert.act_fn(env_name): f(obs, None)
    else:
        try:
            from mairl_jax.reuse import actor

            act = actor.load(run_dir).mode
        except Exception as err:  # a missing run or an older checkout without actor.load: say so, write nothing
            return f"rollouts of {run_dir}: not written ({type(err).__name__}: {err})"
    backend = "native" if jax.default_backend() == "cpu" else "mjx"
    env = registry.make(env_name, backend=backend)
    states, rew = record(env, act, jax.random.PRNGKey(123), episodes)
    success = np.asarray(rew).sum(0) > 0
    report = []
    for kind, idx in (("success", np.flatnonzero(success)), ("failure", np.flatnonzero(~success))):
        if idx.size == 0:
            report.append(f"no {kind} in {episodes} episodes")
            continue
        # every step but the last shows the stepped state; the last step's state is already the next reset
        ep = jax.tree.map(lambda x, i=int(idx[0]): np.asarray(x[:-1, i]), states)
        path = Path(out_dir) / f"rollout_{env_name}_{tag}_{kind}.html"
        report.append(f"{path}: episode {idx[0]}" if save_html(str(path), env, ep) else f"{kind}: render failed")
    return f"{env_name} {tag} ({success.mean():.2f} success of {episodes}): " + "; ".join(report)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("out_dir")
    p.add_argument("--env", default="ur5_reach")
    p.add_argument("--tag", default="mairl", help="method name in the file names")
    p.add_argument("--episodes", type=int, default=64)
    args = p.parse_args(argv)
    print(write(args.run_dir, args.out_dir, args.env, args.tag, args.episodes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
