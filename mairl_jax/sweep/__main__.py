"""`python -m mairl_jax.sweep`: the seed sweep command line."""
import sys

from mairl_jax.sweep.command import main

sys.exit(main())
