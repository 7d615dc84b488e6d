"""Host-side sinks: console progress and the JSONL metrics file of a run."""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path


class JsonlSink:
    """Append-only metrics.jsonl; on resume, rows past the restored iteration are dropped."""

    def __init__(self, path: Path, keep_until_iteration: int | None):
        self.path = path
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


class Progress:
    """One console line per chunk: iteration, iterations/s, ETA and key metrics."""

    def __init__(self, total: int, start: int, stream=sys.stdout):
        self.total, self.start, self.t0, self.stream = total, start, time.time(), stream

    def update(self, iteration: int, metrics: dict) -> None:
        done = iteration - self.start
        rate = done / max(time.time() - self.t0, 1e-9)
        eta = (self.total - iteration) / rate if rate > 0 else math.inf
        shown = " ".join(f"{k}={v:.3g}" for k, v in metrics.items() if isinstance(v, (int, float)))
        print(f"[{iteration}/{self.total}] {rate:.2f} it/s ETA {_fmt(eta)} {shown}", file=self.stream, flush=True)


def _fmt(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    return f"{m}m{s:02d}s"
