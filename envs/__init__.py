"""The environments: the bottom layer of the project (nothing here imports mairl_jax). `envs.registry` lists them."""
from envs import _quiet

_quiet.install()  # mujoco-mjx's "Failed to import warp" start-up prints, unless MAIRL_VERBOSE=1
