"""Bad input gets one clear line and its own exit code, never a traceback, and writes nothing.

Every case runs the CLI (or the sweep) in-process on `--preset tiny --env gridworld` (so a case that wrongly
started training would still be short) and must fail before anything is jitted (jax.jit is watched, not timed).
"""
from __future__ import annotations

import dataclasses
import os
import stat
import typing
from pathlib import Path

import jax
import pytest

from envs import registry
from mairl_jax import algos, cli, data, validate
from mairl_jax.sweep import command as sweep
from mairl_jax.run import runner as runner_module
from mairl_jax.baselines import dispatch
from mairl_jax.config import Config, preset_config, to_dict
from _fs import tree

registry.names()  # import the env modules now
BASE = ["--preset", "tiny", "--env", "gridworld"]


# --- set-ups: each gets tmp_path and returns nothing; RUN = tmp_path / "run" --------------------------------------

def _file_in_the_way(tmp: Path) -> None:
    (tmp / "run").write_text("not a directory\n")


def _read_only_parent(tmp: Path) -> None:
    (tmp / "ro").mkdir()
    (tmp / "ro").chmod(stat.S_IRUSR | stat.S_IXUSR)


def _existing_run(tmp: Path) -> None:
    """A run dir made by a valid tiny config: config.json plus a metrics file and a (fake) checkpoint step."""
    run = tmp / "run"
    (run / "checkpoints" / "step_20").mkdir(parents=True)
    (run / "checkpoints" / "step_20" / "meta.json").write_text("{}\n")
    cfg = dataclasses.replace(preset_config("gridworld", "tiny"), run_dir=str(run))
    from mairl_jax.store import rundir as ckpt

    ckpt.write_config(run, to_dict(cfg))
    (run / "metrics.jsonl").write_text('{"iteration": 20}\n')


def _soft_action_demos(tmp: Path) -> None:
    """A GridWorld demo file (valid format) whose act row 3 of episode 1 is not one-hot."""
    from envs import gridworld as gw

    env = gw.make_gridworld()
    demos = data.from_episodes("gridworld", gw.sample_episodes(gw.expert_policy(env), env, 0, 3, 5))
    act = demos.act.copy()
    act[8] = 0.2
    data.save(tmp / "soft.npz", data.Demonstrations("gridworld", demos.obs, act, demos.rew, demos.ep_len,
                                                    demos.terminated))


def _interrupt_before_training(monkeypatch) -> None:
    """Ctrl-C after the run dir, config.json and demos.npz were written, before anything is compiled."""
    def interrupted(cfg, env):
        run = Path(cfg.run_dir)
        if not ((run / "config.json").exists() and (run / "demos.npz").exists()):
            raise AssertionError("the interrupt was meant to come after the run wrote its first files")
        raise KeyboardInterrupt
    monkeypatch.setattr(runner_module, "Mairl", interrupted)


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    args: tuple[str, ...]  # "{tmp}" is replaced by the test's tmp_path
    code: int
    message: str  # a substring of the one stderr line
    setup: typing.Callable | None = None
    entry: str = "cli"  # or "sweep"
    patch: typing.Callable | None = None  # monkeypatch -> None

    def argv(self, tmp: Path) -> list[str]:
        args = [a.replace("{tmp}", str(tmp)) for a in self.args]
        if "--run-dir" not in args:
            args += ["--run-dir", str(tmp / "run")]
        if self.entry == "sweep":
            args = ["--seeds", "2", "--compile-cache", "off", *args]
        return BASE + args


MUST_BE_POSITIVE = "must be an integer >= 1"
CASES = [
    Case("num-envs-negative", ("--train.num-envs", "-4"), 2, f"--train.num-envs -4: {MUST_BE_POSITIVE}"),
    Case("num-envs-zero", ("--train.num-envs", "0"), 2, f"--train.num-envs 0: {MUST_BE_POSITIVE}"),
    Case("horizon-zero", ("--train.horizon", "0"), 2, f"--train.horizon 0: {MUST_BE_POSITIVE}"),
    Case("iters-per-chunk-zero", ("--train.iters-per-chunk", "0"), 2, f"--train.iters-per-chunk 0: {MUST_BE_POSITIVE}"),
    Case("iterations-zero", ("--train.iterations", "0"), 2, f"--train.iterations 0: {MUST_BE_POSITIVE}"),
    Case("iterations-negative", ("--train.iterations", "-20"), 2, f"--train.iterations -20: {MUST_BE_POSITIVE}"),
    Case("iterations-minus-one", ("--train.iterations", "-1"), 2, f"--train.iterations -1: {MUST_BE_POSITIVE}"),
    Case("iterations-not-a-multiple", ("--train.iterations", "30"), 2,
         "--train.iterations 30: must be a positive multiple of --train.iters-per-chunk (20)"),
    Case("disc-lr-negative", ("--disc.lr", "-1"), 2, "--disc.lr -1.0: must be a finite number >= 0"),
    Case("policy-lr-nan", ("--policy.lr", "nan"), 2, "--policy.lr nan: must be a finite number > 0"),
    Case("eval-episodes-zero", ("--train.eval-episodes", "0"), 2, f"--train.eval-episodes 0: {MUST_BE_POSITIVE}"),
    Case("gamma-above-one", ("--train.gamma", "1.5"), 2, "--train.gamma 1.5: must be a number in (0, 1]"),
    Case("buffer-below-num-envs", ("--train.buffer-size", "8"), 2, "--train.buffer-size 8: must be >= --train.num-envs (16)"),
    Case("preset-unknown", ("--preset", "foo"), 2, "--preset foo: must be one of paper, ours, cpu, gpu, tiny"),
    Case("env-unknown", ("--env", "foo"), 2, "--env foo: must be one of "),
    Case("reward-map-on-halfcheetah", ("--env", "halfcheetah", "--reward-map", "{tmp}/map.npy"), 2,
         "this env (halfcheetah) has no reward map (envs that take one: gridworld)"),
    Case("demos-not-one-hot", ("--demos", "{tmp}/soft.npz"), 2,
         "soft.npz: episode 1, field 'act': expected one-hot rows of length 5 (discrete env), found", _soft_action_demos),
    Case("run-dir-is-a-file", (), 4, "/run: it is a file, not a directory (--run-dir)", _file_in_the_way),
    Case("run-dir-below-a-file", ("--run-dir", "{tmp}/run/sub"), 4, "/run is not a directory", _file_in_the_way),
    Case("run-dir-not-writable", ("--run-dir", "{tmp}/ro/run"), 4, "/ro/run: cannot be created: ", _read_only_parent),
    Case("existing-run-bad-flag", ("--train.num-envs", "0"), 2, f"--train.num-envs 0: {MUST_BE_POSITIVE}", _existing_run),
    Case("existing-run-interrupted", (), 130, "interrupted before training started; nothing written; the earlier "
         "checkpoints are kept", _existing_run, patch=_interrupt_before_training),
    Case("interrupted-before-training", (), 130, "interrupted before training started; nothing written",
         patch=_interrupt_before_training),
    Case("sweep-bad-flag", ("--train.num-envs", "0"), 2, f"--train.num-envs 0: {MUST_BE_POSITIVE}", entry="sweep"),
    Case("sweep-bad-grid-value", ("--grid", "disc.lr=1e-3,-1"), 2, "--disc.lr -1.0: must be a finite number >= 0",
         entry="sweep"),
    Case("sweep-run-dir-is-a-file", (), 4, "/run: it is a file, not a directory (--run-dir)", _file_in_the_way,
         entry="sweep"),
    Case("sweep-run-dir-not-writable", ("--run-dir", "{tmp}/ro/run"), 4, "/ro/run: cannot be created: ",
         _read_only_parent, entry="sweep"),
]




@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_with_its_exit_code_and_writes_nothing(case, tmp_path, capsys, monkeypatch):
    if case.setup is not None:
        case.setup(tmp_path)
    if case.setup is _read_only_parent and os.geteuid() == 0:  # root writes anyway: deny as a user would be
        ro = str(tmp_path / "ro")
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if os.fspath(p) == ro else real(p, mode, **kw))
    if case.patch is not None:
        case.patch(monkeypatch)
    before = tree(tmp_path)
    capsys.readouterr()
    jitted = []  # every case fails before anything is jitted (so nothing is compiled or trained)
    real_jit = jax.jit
    monkeypatch.setattr(jax, "jit", lambda *a, **k: jitted.append(a[:1]) or real_jit(*a, **k))
    try:
        code = (sweep.main if case.entry == "sweep" else cli.main)(case.argv(tmp_path))
    except SystemExit as exit_:  # tyro's own usage errors exit this way
        code = exit_.code
    out = capsys.readouterr()
    lines = [line for line in out.err.splitlines() if line.strip()]
    assert "Traceback" not in out.err
    assert code == case.code, out.err
    assert len(lines) == 1, out.err
    assert case.message in lines[0], lines[0]
    assert lines[0].startswith("error: " if case.code != 130 else "interrupted")
    assert tree(tmp_path) == before  # nothing written: a fresh run dir is not left behind, an old one is unchanged
    assert not jitted, f"jitted {jitted}: did it compile or train?"


def test_list_envs(capsys):
    assert cli.main(["--list-envs"]) == 0
    assert capsys.readouterr().out.split() == registry.names()


# --- check_config: the table covers every numeric field, and every preset passes ---------------------------------

def _numeric(t) -> bool:
    args = [a for a in typing.get_args(t) if a is not type(None)] if typing.get_origin(t) is typing.Union else [t]
    return any(a in (int, float) for a in args)


def test_every_numeric_config_field_has_a_range():
    numeric = {path for path, t in validate.leaf_fields() if _numeric(t)}
    missing = sorted(numeric - set(validate.FIELDS))
    assert not missing, f"add a line for each to validate.FIELDS: {missing}"
    leaves = {path for path, _ in validate.leaf_fields()}
    stale = sorted(set(validate.FIELDS) - leaves)
    assert not stale, f"validate.FIELDS names fields that Config does not have: {stale}"


ALGOS = tuple(algos.names())


@pytest.mark.parametrize("algo", ALGOS)
def test_valid_configs_pass_check_config(algo):
    for preset in typing.get_args(typing.get_type_hints(Config)["preset"]):
        envs = registry.names() if algo == "mairl" else ["gridworld"]
        for env in (e for e in envs if preset in validate.GRIDWORLD_PRESETS or registry.info(e).family != "gridworld"):
            cfg = preset_config(env, preset) if algo == "mairl" else dispatch.config_for(algo, "gridworld", preset)
            validate.check_config(cfg)  # raises on a preset that its own ranges refuse
    # and the tiny one as the CLI builds it
    validate.check_config(cli.parse([*BASE, "--algo", algo]))


def test_reward_map_is_taken_by_gridworld():
    cfg = dataclasses.replace(preset_config("gridworld", "tiny"), reward_map="map.npy")
    validate.check_config(cfg)
    assert validate.env_takes("gridworld", "reward_map") and not validate.env_takes("halfcheetah", "reward_map")
