"""A record of one test-suite measurement (docs/results/test_suite.json), from the logs of the run itself:

    time CI=true MAIRL_TEST_TIMES=T.txt bash .ci/run > LOG 2>&1     # a fresh clone; LOG ends with `time`'s lines
    python -m experiments.suite_record --label idle --log LOG --times T.txt --commit SHA [--load LOAD.txt]
        [--note "..."] --out docs/results/test_suite.json

LOAD.txt: /proc/loadavg lines sampled while the suite ran (its 1-minute column gives the load range). An entry of
the same label is replaced. The record holds the pytest summary, pytest's and the whole command's seconds, the
seconds per test file (setup + call + teardown, summed) and the slowest tests.
"""
from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

_SUMMARY = re.compile(r"=*\s*((?:\d+ \w+,? ?)+) in ([\d.]+)s")
_REAL = re.compile(r"^real\s+(\d+)m([\d.]+)s", re.M)


def parse_log(text: str) -> dict:
    """{'counts': {'passed': N, ...}, 'pytest_s': S, 'total_s': T or None} from a pytest log ending in `time`."""
    found = _SUMMARY.findall(text)
    if not found:
        raise ValueError("no pytest summary line ('N passed ... in S s') in the log")
    counts_text, seconds = found[-1]
    counts = {word: int(n) for n, word in re.findall(r"(\d+) (\w+)", counts_text)}
    real = _REAL.findall(text)
    total = round(int(real[-1][0]) * 60 + float(real[-1][1]), 1) if real else None
    return {"counts": counts, "pytest_s": float(seconds), "total_s": total}


def parse_times(text: str, top: int = 15) -> dict:
    """Seconds per file and the slowest tests from MAIRL_TEST_TIMES lines '<cpu_s> <wall_s> <test id>'."""
    per_file: dict[str, float] = defaultdict(float)
    tests = []
    for line in text.splitlines():
        cpu, wall, nodeid = line.split(" ", 2)
        per_file[nodeid.split("::", 1)[0]] += float(wall)
        tests.append((float(wall), nodeid))
    tests.sort(reverse=True)
    return {"test_seconds_sum": round(sum(w for w, _ in tests), 1),
            "per_file_s": {f: round(s, 1) for f, s in sorted(per_file.items(), key=lambda kv: -kv[1])},
            "slowest": [{"test": n, "s": w} for w, n in tests[:top]]}


def load_range(text: str) -> list[float] | None:
    """[min, max] of the 1-minute load average over /proc/loadavg samples."""
    values = [float(line.split()[0]) for line in text.splitlines() if line.strip()]
    return [min(values), max(values)] if values else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--label", required=True)
    p.add_argument("--log", type=Path, required=True)
    p.add_argument("--times", type=Path)
    p.add_argument("--load", type=Path)
    p.add_argument("--commit", required=True)
    p.add_argument("--command", default="time CI=true MAIRL_TEST_TIMES=T.txt bash .ci/run (a fresh clone)")
    p.add_argument("--note", default="")
    p.add_argument("--out", type=Path, default=Path("docs/results/test_suite.json"))
    a = p.parse_args(argv)
    try:
        entry = {"label": a.label, "commit": a.commit, "command": a.command, "device": "2-core x86_64 CPU",
                 **parse_log(a.log.read_text(errors="replace"))}
        if a.times:
            entry.update(parse_times(a.times.read_text()))
        if a.load:
            entry["load_1min"] = load_range(a.load.read_text())
    except (OSError, ValueError) as e:
        p.error(str(e))
    entry["note"] = a.note
    doc = json.loads(a.out.read_text()) if a.out.exists() else {"runs": []}
    doc["runs"] = [r for r in doc["runs"] if r["label"] != a.label] + [entry]
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{a.label}: {entry['counts']} pytest {entry['pytest_s']} s, total {entry['total_s']} s -> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
