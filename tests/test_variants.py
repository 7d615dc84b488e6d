"""What a configuration runs is said by the config: `--preset paper` is the paper's MAIRL (no deviations, the
plain label), every other preset's additions are named, and docs/DESIGN.md's deviation table lists them all."""
import dataclasses
from pathlib import Path

import pytest

from mairl_jax import variants
from mairl_jax.config import preset_config

DESIGN = Path(__file__).resolve().parents[1] / "docs" / "DESIGN.md"


@pytest.mark.parametrize("env", ["halfcheetah", "ant", "ur5_reach", "pointmass"])
def test_paper_preset_is_the_paper(env):
    cfg = preset_config(env, "paper", reward_input="s,a")
    assert variants.deviations(cfg) == {} and variants.label(cfg) == "MAIRL(s,a)"
    assert cfg.policy.expert_term_weight == 0 and cfg.train.entropy_weight == 0.1
    assert cfg.policy.updates_per_iter == 1 and cfg.train.num_envs == 256 and cfg.train.horizon == 100


def test_every_deviation_of_ours_is_in_the_design_table():
    table = DESIGN.read_text().split("## Deviations from the paper", 1)[1].split("\n## ", 1)[0]
    for env in ("halfcheetah", "ur5_grasp"):
        for preset in ("ours", "cpu", "gpu"):
            for field in variants.deviations(preset_config(env, preset, reward_input="s,a")):
                assert f"`{field}`" in table, (env, preset, field)


def test_labels_name_the_additions():
    cfg = preset_config("halfcheetah", "cpu", reward_input="s,a")
    assert variants.label(cfg) == "MAIRL(s,a) + D-weighted BC (w=1)"
    control = dataclasses.replace(cfg, disc=dataclasses.replace(cfg.disc, lr=0.0))
    assert variants.label(control).endswith("D frozen at init (control)")
    assert variants.label(variants.with_paper_generator(cfg)) == "MAIRL(s,a)"
    assert "train.entropy_weight=1.0" in variants.describe(cfg)
    bc = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, bc_weight=10.0, expert_term_weight=0.0))
    assert variants.label(bc) == "MAIRL(s,a) + BC (lambda=10)"
