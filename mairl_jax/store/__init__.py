"""The run directory on disk: atomic files, digests, Orbax checkpoints, the run-dir guard."""
