"""The demonstrations shipped in mairl_jax/data/experts/ load, match their env's dimensions, and agree with their meta."""
import json
from pathlib import Path

import numpy as np
import pytest

from mairl_jax import data
from mairl_jax.run.inputs import EXPERTS_DIR

EXPERTS = EXPERTS_DIR
# obs / action sizes of brax's envs (contact forces excluded); asserted against BraxEnv in tests/test_brax_envs.py
DIMS = {"halfcheetah": (17, 6), "ant": (27, 8)}


@pytest.mark.parametrize("env", sorted(DIMS))
def test_shipped_demos_load_and_match_meta(env):
    path = EXPERTS / f"{env}.npz"
    assert path.exists(), f"{path} is not shipped"
    obs_dim, act_dim = DIMS[env]
    demos = data.load(path, obs_dim=obs_dim, act_dim=act_dim, env=env)  # strict validation, raises on mismatch
    meta = json.loads((EXPERTS / f"{env}_meta.json").read_text())
    assert demos.num_episodes == meta["episodes"] == 50
    assert np.isclose(np.mean(demos.returns()), meta["expert_return"]["mean"], rtol=1e-4)
    assert meta["expert_return"]["mean"] > meta["random_return"]["mean"] + 1000.0
    with pytest.raises(data.DemoError):
        data.load(path, obs_dim=obs_dim + 1, act_dim=act_dim, env=env)
