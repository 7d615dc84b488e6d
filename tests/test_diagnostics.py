"""Learning diagnostics reach the user: metrics.jsonl rows, the progress line and TensorBoard event files."""
import json
import struct

import numpy as np
import pytest

from mairl_jax import cli
from mairl_jax.core.diagnostics import pearson

DIAGNOSTICS = ("disc_acc_expert", "disc_acc_policy", "disc_logit_expert", "disc_logit_policy", "r_hat_corr",
               "f_corr", "policy_entropy", "model_err_1", "model_err_k", "grad_norm", "disc_grad_norm",
               "dyn_grad_norm")


def _events(path):
    """Scalar (tag, step, value) triples of a TensorBoard event file (TFRecord framing of Event protos)."""
    from tensorboardX.proto.event_pb2 import Event

    out, data = [], path.read_bytes()
    i = 0
    while i < len(data):
        (n,) = struct.unpack("<Q", data[i:i + 8])
        ev = Event.FromString(data[i + 12:i + 12 + n])
        out += [(v.tag, ev.step, v.simple_value) for v in ev.summary.value]
        i += 12 + n + 4
    return out


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("diag")
    argv = ["--env", "pointmass", "--preset", "tiny", "--seed", "0", "--run-dir", str(run_dir)]
    assert cli.main(argv) == 0
    return run_dir


def test_metrics_rows_carry_every_diagnostic(tiny_run):
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    for key in DIAGNOSTICS:
        assert all(np.isfinite(r[key]) for r in rows), key
    assert all(0.0 <= r["disc_acc_expert"] <= 1.0 and -1.0 <= r["r_hat_corr"] <= 1.0 for r in rows)


def test_tensorboard_event_files_hold_the_diagnostics(tiny_run):
    files = list((tiny_run / "tensorboard").glob("events.out.tfevents.*"))
    assert files, "no TensorBoard event file"
    scalars = [e for f in files for e in _events(f)]
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    tags = {t for t, _, _ in scalars}
    for key in ("disc/disc_acc_expert", "train/r_hat_corr", "policy/policy_entropy", "model/model_err_k",
                "policy/grad_norm", "train/return_mean"):
        assert key in tags, (key, sorted(tags))
    last = {t: v for t, s, v in scalars if s == rows[-1]["iteration"]}
    assert np.isclose(last["train/return_mean"], rows[-1]["return_mean"], rtol=1e-5)


def test_progress_line_shows_the_diagnostics(tmp_path, capsys):
    argv = ["--env", "pointmass", "--preset", "tiny", "--seed", "1", "--run-dir", str(tmp_path)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    for name in ("d_acc_e=", "d_acc_p=", "r_corr=", "ent=", "f_err1=", "f_errk=", "|g|="):
        assert name in out, (name, out[-500:])


def test_pearson():
    x = np.arange(10.0)
    assert np.isclose(float(pearson(x, 3 * x + 1)), 1.0) and np.isclose(float(pearson(x, -x)), -1.0)
    assert float(pearson(x, np.ones(10))) == 0.0
