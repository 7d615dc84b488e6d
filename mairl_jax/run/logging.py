"""Host-side sinks: console progress, the JSONL metrics file of a run and its TensorBoard event files."""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path


def _summary_writer_class():
    """tensorboardX.SummaryWriter, imported without its optional cloud writers: where google-cloud-storage is
    installed (a dependency of the import extra's libraries) tensorboardX imports it for gs:// log dirs, which
    costs about a second per process; run dirs are local paths."""
    if "tensorboardX" not in sys.modules:
        hidden = [m for m in ("google.cloud.storage", "boto3") if m not in sys.modules]
        sys.modules.update(dict.fromkeys(hidden))  # None: `import m` raises ImportError, tensorboardX skips it
        try:
            import tensorboardX
        finally:
            for m in hidden:
                sys.modules.pop(m, None)
    return sys.modules["tensorboardX"].SummaryWriter


class JsonlSink:
    """Append-only metrics.jsonl; on resume, rows past the restored iteration are dropped. With tensorboard_dir,
    every numeric entry of a row is also written as a TensorBoard scalar at step = the row's iteration."""

    def __init__(self, path: Path, keep_until_iteration: int | None, tensorboard_dir: Path | None = None):
        self.path = path
        self.tb = None
        if tensorboard_dir is not None:
            SummaryWriter = _summary_writer_class()  # a resumed run purges the events past its restored step
            self.tb = SummaryWriter(str(tensorboard_dir), purge_step=(keep_until_iteration or 0) + 1,
                                    flush_secs=10)
        rows = read_jsonl(path)
        if keep_until_iteration is not None:
            rows = [r for r in rows if r.get("iteration", 0) <= keep_until_iteration]
        else:
            rows = []
        path.write_text("".join(json.dumps(r) + "\n" for r in rows))
        self.rows = rows

    def write(self, row: dict) -> None:
        """Appends one row (flushed, so a kill loses at most the current line)."""
        self.rows.append(row)
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if self.tb is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and k != "iteration" and math.isfinite(v):
                    self.tb.add_scalar(_tb_tag(k), v, row["iteration"])
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def _tb_tag(key: str) -> str:
    """Groups TensorBoard scalars: disc_*, dyn_*/model_*, policy_*/grad_*, the rest under train/."""
    for prefix, group in (("disc_", "disc"), ("dyn_", "model"), ("model_", "model"), ("policy_", "policy"),
                          ("grad_", "policy"), ("ppo_", "policy")):
        if key.startswith(prefix):
            return f"{group}/{key}"
    return f"train/{key}"


def read_jsonl(path: Path) -> list[dict]:
    """Rows of a JSONL file; a torn last line (killed mid-write) is ignored."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return rows


# Shown in the progress line when a row has them (short names: the line must stay readable).
PROGRESS_KEYS = {"return_mean": "ret", "return_mean_action": "ret_mean_act", "reward_pearson": "pearson", "disc_loss": "d_loss", "disc_acc_expert": "d_acc_e",
                 "disc_acc_policy": "d_acc_p", "r_hat_corr": "r_corr", "policy_entropy": "ent", "model_err_1": "f_err1",
                 "model_err_k": "f_errk", "grad_norm": "|g|", "ppo_entropy": "ent", "nonfinite": "nonfinite"}


class Progress:
    """One console line per chunk: iteration, iterations/s and ETA (training time: compile excluded), the wall
    time so far with the compile seconds apart, and the diagnostics of PROGRESS_KEYS."""

    def __init__(self, total: int, start: int, stream=None):
        """stream: where lines go (None = the sys.stdout current at each print, so capture and redirection work)."""
        self.total, self.start, self.t0, self.stream = total, start, time.time(), stream
        self.compile_s, self.t_train = 0.0, self.t0

    def compiled(self, compile_s: float) -> None:
        """The chunk is compiled (compile_s seconds): training time counts from now."""
        self.compile_s, self.t_train = compile_s, time.time()

    def update(self, iteration: int, row: dict) -> None:
        """row: a metrics row (the keys of PROGRESS_KEYS that it has are printed)."""
        done, now = iteration - self.start, time.time()
        wall, rate = now - self.t0, done / max(now - self.t_train, 1e-9)
        eta = (self.total - iteration) / rate if rate > 0 else math.inf
        shown = " ".join(f"{name}={row[k]:.3g}" for k, name in PROGRESS_KEYS.items()
                         if isinstance(row.get(k), (int, float)))
        print(f"[{iteration}/{self.total}] {rate:.2f} it/s ETA {_fmt(eta)} wall {_fmt(wall)} (compile "
              f"{self.compile_s:.0f}s) {shown}", file=self.stream or sys.stdout, flush=True)


def _fmt(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    return f"{m}m{s:02d}s"
