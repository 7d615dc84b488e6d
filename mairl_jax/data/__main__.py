"""`python -m mairl_jax.data`: the demonstration command line."""
import sys

from mairl_jax.data.cli import main

sys.exit(main())
