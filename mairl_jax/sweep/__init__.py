"""Many seeds (and grid points) of one configuration as one vmapped program: the command (`command`), its flags
(`flags`), the jitted program (`program`) and the aggregated results (`results`). Run as `python -m mairl_jax.sweep`."""
