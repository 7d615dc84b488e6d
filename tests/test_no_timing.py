"""No pass/fail test asserts wall-clock time: a busy machine must not fail a run whose results are right.

Scans the source of tests/*.py: an `assert` whose test ORDERS (<, <=, >, >=) a wall-time quantity fails this
test. Wall-time quantities: a call of time.time / perf_counter / monotonic (and their _ns forms), a subscript
or attribute named like a wall time (`x["wall_s"]`, `r.elapsed`), a variable named so (`elapsed`, `wall_s`,
`took`, `duration`), and any local variable assigned from an expression that holds one (`t = time.time() - t0`).
Equality checks of such a value (`rec["wall_s"]["mean"] == pytest.approx(20.0)`: a data fixture carried
through) and dicts that merely hold a "wall_s" key are not budgets and pass. Budgets belong in benchmarks
(experiments/bench_guards.py); tests count iterations, env steps or calls.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
CLOCKS = {"time", "perf_counter", "monotonic", "time_ns", "perf_counter_ns", "monotonic_ns", "process_time"}
WALL_TOKENS = {"elapsed", "took", "duration", "seconds", "walltime"}  # name tokens (split at "_") of a wall time
WALL_PAIRS = {("wall", "s"), ("wall", "time"), ("wall", "clock"), ("wall", "seconds")}  # "WALL" alone: grid walls
ORDERING = (ast.Lt, ast.LtE, ast.Gt, ast.GtE)


def _wall_name(name: str) -> bool:
    tokens = [t for t in name.lower().split("_") if t]
    return bool(WALL_TOKENS & set(tokens)) or any(pair in WALL_PAIRS for pair in zip(tokens, tokens[1:]))


def _is_clock_call(node: ast.AST) -> bool:
    if not isinstance(node, ast.Call):
        return False
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
    return name in CLOCKS and (not isinstance(f, ast.Attribute) or
                               (isinstance(f.value, ast.Name) and f.value.id == "time"))


def _wall_quantity(node: ast.AST, tainted: set[str]) -> bool:
    """True if the expression holds a wall-time quantity (see the module docstring)."""
    for sub in ast.walk(node):
        if _is_clock_call(sub):
            return True
        if isinstance(sub, ast.Name) and (sub.id in tainted or _wall_name(sub.id)):
            return True
        if isinstance(sub, ast.Attribute) and _wall_name(sub.attr):
            return True
        if isinstance(sub, ast.Subscript) and isinstance(sub.slice, ast.Constant) and \
                isinstance(sub.slice.value, str) and _wall_name(sub.slice.value):
            return True
    return False


def _tainted_names(func: ast.AST) -> set[str]:
    """Local names assigned (directly or through other tainted names) from a clock call."""
    tainted: set[str] = set()
    changed = True
    while changed:
        changed = False
        for node in ast.walk(func):
            if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign)) and node.value is not None:
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                if not _clocked(node.value, tainted):
                    continue
                for t in targets:
                    for n in ast.walk(t):
                        if isinstance(n, ast.Name) and n.id not in tainted:
                            tainted.add(n.id)
                            changed = True
    return tainted


def _clocked(node: ast.AST, tainted: set[str]) -> bool:
    return any(_is_clock_call(s) or (isinstance(s, ast.Name) and s.id in tainted) for s in ast.walk(node))


def timing_asserts(source: str, filename: str = "<test>") -> list[str]:
    """'file:line: source' of every assert that orders a wall-time quantity."""
    tree = ast.parse(source, filename)
    found = []
    functions = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
    top = ast.Module(body=[n for n in tree.body if not isinstance(n, functions)], type_ignores=[])
    scopes = [n for n in ast.walk(tree) if isinstance(n, functions[:2])] + [top]
    for scope in scopes:
        tainted = _tainted_names(scope)
        for node in ast.walk(scope):
            if not isinstance(node, ast.Assert):
                continue
            for cmp in (c for c in ast.walk(node.test) if isinstance(c, ast.Compare)):
                operands = [cmp.left, *cmp.comparators]
                for op, left, right in zip(cmp.ops, operands, operands[1:]):
                    if isinstance(op, ORDERING) and (_wall_quantity(left, tainted) or _wall_quantity(right, tainted)):
                        found.append(f"{filename}:{node.lineno}: {ast.get_source_segment(source, node)}")
    return sorted(set(found))


def test_no_test_asserts_wall_clock_time():
    found = []
    for path in sorted(TESTS.glob("*.py")):
        found += timing_asserts(path.read_text(), path.name)
    assert not found, "tests must not assert wall-clock time (move it to a benchmark):\n" + "\n".join(found)


@pytest.mark.parametrize("source,flagged", [
    ('def t(s):\n    assert s["wall_s"] <= 90.0\n', True),
    ("import time\ndef t():\n    t0 = time.time()\n    x = time.time() - t0\n    assert x < 5\n", True),
    ("import time\ndef t():\n    start = time.perf_counter()\n    d = time.perf_counter() - start\n    y = d * 2\n"
     "    assert 1.0 > y\n", True),
    ("def t(elapsed):\n    assert elapsed < 5.0, 'slow'\n", True),
    ("def t(r):\n    assert r.train_wall_s >= 0 and r.ok\n", True),
    ('import pytest\ndef t(rec):\n    assert rec["wall_s"]["mean"] == pytest.approx(20.0)\n', False),
    ('def t():\n    rows = [{"iteration": 1, "wall_s": 3.0}]\n    assert len(rows) >= 1\n', False),
    ('def t(s):\n    assert s["env_steps"] <= 240000 and s["iterations"] == 300\n', False),
])
def test_the_scan_tells_a_budget_from_a_fixture(source, flagged):
    assert bool(timing_asserts(source)) == flagged, source
