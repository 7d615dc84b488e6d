"""Settings that earn their place: every Config field is set by some preset or listed in docs/DESIGN.md's
"Settings no preset changes" section, and removed fields (config.RETIRED) stay loadable in saved runs."""
import json
import re

import pytest

from conftest import ROOT
from mairl_jax import algos
from mairl_jax.baselines import dispatch
from mairl_jax.config import RETIRED, Config, flatten, from_dict, to_dict
from mairl_jax.store import rundir

PRESETS = ("paper", "ours", "cpu", "gpu", "tiny")
ENVS = ("gridworld", "halfcheetah", "ur5_grasp")  # both families, and binary actions


def _design_section() -> str:
    text = (ROOT / "docs" / "DESIGN.md").read_text()
    start = text.index("## Settings no preset changes")
    end = text.index("\n## ", start + 1)
    return text[start:end]


def _fields_no_preset_changes() -> set[str]:
    default = flatten(to_dict(Config()))
    changed = set()
    for env in ENVS:
        for preset in PRESETS:
            for algo in algos.names():
                cfg = flatten(to_dict(dispatch.config_for(algo, env, preset)))
                changed |= {k for k, v in cfg.items() if v != default[k]}
    return set(default) - changed - {"env", "algo", "preset"}


def test_every_field_no_preset_changes_is_listed_in_design():
    named = set(re.findall(r"`([a-z_]+(?:\.[a-z_0-9]+)?)", _design_section()))
    missing = sorted(_fields_no_preset_changes() - named)
    assert not missing, f"docs/DESIGN.md, Settings no preset changes: list {missing} (or set them in a preset)"


def test_design_names_no_field_that_is_gone():
    fields = set(flatten(to_dict(Config())))
    dotted = set(re.findall(r"`((?:policy|disc|dynamics|critic|train)\.[a-z_0-9]+)", _design_section()))
    stale = sorted(dotted - fields - set(RETIRED))
    assert not stale, stale
    assert not set(RETIRED) & fields, "a retired field is still a Config field"


def _record() -> dict:
    """config.json of a run of the default Config, as JSON values."""
    return json.loads(json.dumps(rundir.run_record(Config())))


def _old_record(**changes) -> dict:
    """config.json as a run made before the RETIRED fields were removed wrote it (`changes` on top)."""
    record = _record()
    for dotted, value in {**RETIRED, **changes}.items():
        group, field = dotted.split(".")
        record[group][field] = value
    return record


def test_old_config_with_retired_fields_at_their_default_resumes_and_loads(tmp_path):
    record = _old_record()
    (tmp_path / "config.json").write_text(json.dumps(record))
    assert rundir.check_config(tmp_path, _record()) == {}
    assert from_dict(record) == Config()


def test_old_config_that_turned_a_retired_field_on_is_refused_by_name(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps(_old_record(**{"disc.grad_penalty": 1.0})))
    with pytest.raises(rundir.ConfigMismatchError, match=r"disc\.grad_penalty: 1\.0 -> missing"):
        rundir.check_config(tmp_path, _record())
