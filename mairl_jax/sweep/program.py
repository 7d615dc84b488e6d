"""The sweep's program: one algorithm's `loop.Program` under vmap, the seed axis sharded over a 1-D 'seed' mesh.

`SeedSweep` is `jit(vmap(program.init))` / `jit(vmap(program.chunk))` with every state leaf sharded on the
seed axis (`NamedSharding(mesh, P('seed'))`) and the program's data replicated; evaluation is the Harness's
act_fn under the same vmap. Seed k uses exactly the keys of a single run (`seed_keys`, as loop.train).
"""
from __future__ import annotations

from typing import Any, Iterator, Sequence

import numpy as np


def padded_count(seeds: int, devices: int) -> int:
    """Smallest multiple of `devices` that is >= `seeds`."""
    return -(-seeds // devices) * devices


def seed_keys(seeds: Sequence[int]):
    """(key_init [S, 2], key_eval [S, 2]) as numpy, derived exactly as runner.run derives them."""
    import jax

    pairs = [jax.random.split(jax.random.PRNGKey(int(s))) for s in seeds]
    return np.stack([np.asarray(p[0]) for p in pairs]), np.stack([np.asarray(p[1]) for p in pairs])


def local_rows(x) -> dict[int, np.ndarray]:
    """{global seed index: host copy of that row} for the rows of a seed-sharded array held by this process."""
    out = {}
    for shard in x.addressable_shards:
        start = (shard.index[0].start or 0) if shard.index else 0
        data = np.asarray(shard.data)
        for j in range(data.shape[0]):
            out.setdefault(start + j, data[j])
    return out


class SeedSweep:
    """One grid point's training program: the state of `num_seeds` (padded) seeds sharded over a 'seed' mesh.

    harness: a loop.Harness with a `program` (its owner has .cfg and .env; cfg.seed and cfg.run_dir are not
    used); without it, `algo` (a trainer.Mairl) and `expert` (Transitions [M]) give runner.trainer_harness's.
    """

    def __init__(self, algo, expert, num_seeds: int, devices=None, harness=None):
        import jax
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

        if harness is None:
            from mairl_jax.run.runner import trainer_harness

            harness = trainer_harness(algo.cfg, algo, expert, "MAIRL")
        self.harness, program = harness, harness.program
        self.algo = program.owner if algo is None else algo
        self.eval_env = harness.scoring_env(self.algo.env)
        self.eval_episodes = self.algo.cfg.train.eval_episodes
        expert = program.data
        devices = list(jax.devices() if devices is None else devices)
        self.mesh = Mesh(np.asarray(devices), ("seed",))
        self.num_devices = len(devices)
        self.num_seeds = num_seeds
        self.num_computed = padded_count(num_seeds, len(devices))
        self.seed_sharding = NamedSharding(self.mesh, P("seed"))
        self.replicated = NamedSharding(self.mesh, P())
        self.expert = jax.tree.map(lambda x: self._global(np.asarray(x), self.replicated), expert)
        k_init, k_eval = seed_keys(range(self.num_computed))
        self.key_init = self._global(k_init, self.seed_sharding)
        self.key_eval = self._global(k_eval, self.seed_sharding)
        sh = self.seed_sharding
        self.init = jax.jit(jax.vmap(program.init, in_axes=(0, None)), out_shardings=sh)
        self.chunk = jax.jit(jax.vmap(program.chunk, in_axes=(0, None)), out_shardings=(sh, sh), donate_argnums=0)
        self.evaluate = jax.jit(jax.vmap(self._eval_one, in_axes=(0, 0, None)), out_shardings=sh)
        self.evaluate_pair = jax.jit(jax.vmap(self._eval_pair), out_shardings=(sh, sh))

    @staticmethod
    def _global(x: np.ndarray, sharding):
        """A global array from a host array every process holds in full (works with several processes)."""
        import jax

        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    def _eval_one(self, state, key_eval, iteration):
        """loop.train's per-chunk evaluation of one seed: returns [eval_episodes]."""
        import jax
        from mairl_jax.run import evaluate

        return evaluate.episode_returns(self.eval_env, self.harness.act_fn(state, False),
                                        jax.random.fold_in(key_eval, iteration), self.eval_episodes)

    def _eval_pair(self, state, key_sampled, key_mean):
        """One seed's (sampled [E], mean action [E]) returns in one program (evaluate.episode_returns_pair)."""
        from mairl_jax.run import evaluate

        return evaluate.episode_returns_pair(self.eval_env, self.harness.act_fn(state, False),
                                             self.harness.act_fn(state, True), key_sampled, key_mean,
                                             self.eval_episodes)

    def eval_pair(self, state, iteration: int):
        """([S_pad, E], [S_pad, E]) sampled / mean-action returns of every seed with loop.train's chunk keys."""
        import jax

        keys = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, iteration)))(self.key_eval)
        return self.evaluate_pair(state, keys[:, 0], keys[:, 1])

    def final_returns(self, state):
        """([S_pad, E], [S_pad, E]): every seed's final evaluation at once, with loop.finalize's keys."""
        import jax

        from mairl_jax.run.loop import final_eval_keys

        keys = jax.vmap(final_eval_keys)(self.key_eval)
        return self.evaluate_pair(state, keys[:, 1], keys[:, 2])

    def compiled_step(self, state):
        """(state -> one chunk of every seed, compile seconds): the chunk compiled ahead of time."""
        import time

        from mairl_jax.run import memory

        t0 = time.time()
        compiled = self.chunk.lower(state, self.expert).compile()
        memory.check_compiled(compiled)  # XLA's temporaries included: refused (one line) before it first runs
        return (lambda s: compiled(s, self.expert)), time.time() - t0

    def init_state(self):
        """The vmapped initial state [S_pad, ...], sharded over the seed axis."""
        return self.init(self.key_init, self.expert)

    def step(self, state):
        """One chunk of every seed: (state, metrics {name: [S_pad, iters_per_chunk]})."""
        return self.chunk(state, self.expert)

    def local_seeds(self) -> list[int]:
        """The real seeds whose rows this process holds, ascending."""
        return sorted(k for k in local_rows(self.key_init) if k < self.num_seeds)

    def seed_state(self, state, seed: int):
        """Seed `seed`'s slice of the state, copied onto this process's first device (it must hold that row)."""
        import jax

        device = jax.local_devices()[0]

        def row(x):
            for shard in x.addressable_shards:
                start = (shard.index[0].start or 0) if shard.index else 0
                if start <= seed < start + shard.data.shape[0]:
                    return jax.device_put(shard.data[seed - start], device)
            raise KeyError(f"seed {seed} is not held by process {jax.process_index()}")

        return jax.tree.map(row, state)

    def seed_states(self, state) -> Iterator[tuple[int, Any]]:
        """(seed, that seed's state) for this process's real seeds, one at a time (one seed on the host at once)."""
        for k in self.local_seeds():
            yield k, self.seed_state(state, k)
