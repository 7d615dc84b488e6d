"""The project's import graph, read from the source with `ast` (nothing is imported): no circles, and layers.

Every `import` / `from ... import` statement of a project module counts, wherever it stands: at module level,
inside a function (a lazy import that only breaks a circle is still a circle), under `try`. Only imports of the
project's own packages (`mairl_jax`, `envs`, `experiments`) are edges; third-party ones (brax, mujoco, optional
packages) are not. `from pkg import name` is an edge to `pkg.name` when that is a module, else to `pkg`. Not
seen: imports built at run time (`importlib.import_module(f"...")`) and `if TYPE_CHECKING:` blocks (never run).

Layers, from the bottom; a module may import its own layer or any layer below it, never one above (a module's
layer is that of the longest prefix in LAYERS):

  0  envs                                   the environments; imports nothing of mairl_jax or experiments
  1  mairl_jax.{types,config,variants}      settings and shared types
     mairl_jax.nets, mairl_jax.store        the learned functions; the run directory on disk
  2  mairl_jax.core, mairl_jax.data         the jitted MAIRL step; demonstrations
  3  mairl_jax.run                          one run on the host (loop, inputs, evaluation, logging, plots)
  4  mairl_jax.validate, mairl_jax.baselines (with the algorithm registry), mairl_jax.algos
  5  mairl_jax.cli, mairl_jax.reuse         the command line; using a finished run
  6  mairl_jax.sweep                        many seeds: above the single-run command line it reuses
  7  experiments                            scripts and benchmarks; nothing of mairl_jax or envs imports them

Run `python tests/test_imports.py` to print the graph's circles and upward imports.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("envs", "mairl_jax", "experiments")
LAYERS = {
    "envs": 0,
    "mairl_jax": 1, "mairl_jax.types": 1, "mairl_jax.config": 1, "mairl_jax.variants": 1, "mairl_jax.nets": 1,
    "mairl_jax.store": 1,
    "mairl_jax.core": 2, "mairl_jax.data": 2,
    "mairl_jax.run": 3,
    "mairl_jax.validate": 4, "mairl_jax.baselines": 4, "mairl_jax.algos": 4,
    "mairl_jax.cli": 5, "mairl_jax.reuse": 5,
    "mairl_jax.sweep": 6,
    "experiments": 7,
}
# Circles known and owned elsewhere: members -> why. test_no_import_cycles fails on any other circle, and on an
# entry here that is gone (delete it then), so the list can only shrink.
KNOWN_CYCLES: dict[tuple[str, ...], str] = {}


def project_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every .py file of PACKAGES (a package is its __init__.py)."""
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST):
    """Every Import / ImportFrom of the tree, skipping the bodies of `if TYPE_CHECKING:`."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def imports_of(name: str, path: Path, mods: dict[str, Path]) -> dict[str, int]:
    """Project modules imported by module `name` (source `path`) -> the first line importing each."""
    is_pkg = path.name == "__init__.py"
    out: dict[str, int] = {}

    def add(target: str, line: int) -> None:
        if target in mods and target != name:
            out[target] = min(line, out.get(target, line))

    for node in _import_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
            continue
        if node.level:  # relative: resolve against this module's package
            base = name.split(".") if is_pkg else name.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            module = ".".join(base + ([node.module] if node.module else []))
        else:
            module = node.module or ""
        for alias in node.names:
            sub = f"{module}.{alias.name}"
            add(sub if sub in mods else module, node.lineno)
    return out


def import_graph() -> dict[str, dict[str, int]]:
    mods = project_modules()
    return {name: imports_of(name, path, mods) for name, path in mods.items()}


def layer(module: str) -> int:
    """The layer of the longest prefix of `module` in LAYERS (see the module docstring)."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in LAYERS:
            return LAYERS[".".join(parts[:n])]
    raise KeyError(f"{module}: no layer in LAYERS (add its package)")


def components(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted: every module of one
    imports every other, directly or not."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []
    counter = [0]
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return sorted(comps)


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One shortest circle per component (see components), closed by repeating its start."""
    return [_one_circle(graph, comp) for comp in components(graph)]


def _one_circle(graph: dict[str, dict[str, int]], comp: list[str]) -> list[str]:
    """A shortest circle through comp[0] inside the component (breadth-first), closed by repeating its start."""
    members, start = set(comp), comp[0]
    parent = {start: None}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    path = [v]
                    while parent[path[-1]] is not None:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w in members and w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"not a strongly connected component: {comp}")


def upward(graph: dict[str, dict[str, int]]) -> list[tuple[str, int, str]]:
    """(importer, line, imported) for every import of a higher layer."""
    return [(a, line, b) for a, deps in sorted(graph.items()) for b, line in sorted(deps.items())
            if layer(b) > layer(a)]


def _describe(graph, comp: list[str]) -> str:
    """The component's modules and one circle through its first, with the line of each import."""
    circle = _one_circle(graph, comp)
    return (f"{len(comp)} modules in one circle ({', '.join(comp)}), e.g. "
            + " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(circle, circle[1:])) + f" -> {circle[-1]}")


# ---------------------------------------------------------------------------------------------------------------
def test_graph_is_read():
    """The walker sees the project (guards against a test that passes because it found nothing)."""
    graph = import_graph()
    assert {"envs.registry", "envs.gridworld", "mairl_jax.data", "mairl_jax.cli", "mairl_jax.sweep"} <= set(graph)
    assert "envs.base" in graph["envs.gridworld"]
    assert "mairl_jax.data" in graph["mairl_jax.run.inputs"]
    assert sum(len(d) for d in graph.values()) > 100


def test_walker_sees_function_level_and_relative_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from . import b\nimport envs.base\ndef f():\n    from mairl_jax import data\n"
                   "    from mairl_jax.data import load\nif TYPE_CHECKING:\n    import mairl_jax.cli\n")
    mods = {"envs.base": None, "envs.b": None, "mairl_jax.data": None, "mairl_jax.cli": None, "envs.m": src}
    assert imports_of("envs.m", src, mods) == {"envs.b": 1, "envs.base": 2, "mairl_jax.data": 4}


def test_cycle_finder():
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1, "d": 1}, "d": {}, "e": {"e": 1}}
    assert cycles(graph) == [["a", "b", "c", "a"]]


def test_no_import_cycles():
    graph = import_graph()
    found = components(graph)
    new = [c for c in found if tuple(c) not in KNOWN_CYCLES]
    assert not new, "import circles:\n" + "\n".join(_describe(graph, c) for c in new)
    gone = set(KNOWN_CYCLES) - {tuple(c) for c in found}
    assert not gone, f"no longer circles, delete them from KNOWN_CYCLES: {sorted(gone)}"


def test_envs_import_nothing_of_mairl_jax():
    graph = import_graph()
    bad = [f"{a} line {line} imports {b}" for a, deps in sorted(graph.items()) if a.split(".")[0] == "envs"
           for b, line in sorted(deps.items()) if b.split(".")[0] != "envs"]
    assert not bad, "envs is the bottom layer:\n" + "\n".join(bad)


def test_no_upward_imports():
    found = upward(import_graph())
    assert not found, "imports of a higher layer (see this file's docstring):\n" + "\n".join(
        f"{a} (layer {layer(a)}) line {line} imports {b} (layer {layer(b)})" for a, line, b in found)


def test_one_registration_path_for_every_env():
    """envs/registry.py lists the built-in envs; no other module of the project calls register() (no env registers
    itself as a side effect of an import), and importing the registry imports neither brax nor mujoco."""
    import os
    import subprocess

    callers = []
    for name, path in project_modules().items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call) and name != "envs.registry":
                f = node.func
                bare = isinstance(f, ast.Name) and f.id == "register"
                dotted = isinstance(f, ast.Attribute) and f.attr == "register"
                if bare or (dotted and getattr(f.value, "id", "") == "registry"):
                    callers.append(f"{name} line {node.lineno}")
    assert not callers, "register() outside envs/registry.py: " + ", ".join(callers)
    code = ("import sys; from envs import registry; names = registry.names(); "
            "print(len(names), 'brax' in sys.modules, 'mujoco' in sys.modules, 'ur5_grasp' in names)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=dict(os.environ, JAX_PLATFORMS="cpu"),
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    count, brax, mujoco, ur5 = out.stdout.split()
    assert int(count) > 10 and (brax, mujoco, ur5) == ("False", "False", "True"), out.stdout


def test_mujoco_mjx_warp_lines_are_silenced_unless_verbose():
    """mujoco-mjx prints "Failed to import warp" (no logger) when its optional warp backend is absent: envs'
    import hook (envs/_quiet.py) drops those lines; MAIRL_VERBOSE=1 keeps them."""
    import importlib.util
    import os
    import subprocess

    if importlib.util.find_spec("mujoco") is None or importlib.util.find_spec("warp") is not None:
        import pytest

        pytest.skip("needs mujoco without warp")
    cmd = [sys.executable, "-c", "import envs, mujoco.mjx; print('imported')"]
    for verbose, shown in (("0", False), ("1", True)):
        env = dict(os.environ, JAX_PLATFORMS="cpu", MAIRL_VERBOSE=verbose)
        out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        assert out.stdout.rstrip().endswith("imported")
        assert ("Failed to import warp" in out.stdout + out.stderr) == shown, (verbose, out.stdout, out.stderr)


if __name__ == "__main__":
    g = import_graph()
    print(f"{len(g)} modules, {sum(len(d) for d in g.values())} imports between them")
    for c in components(g):
        print("circle:", _describe(g, c))
    for a, line, b in upward(g):
        print(f"upward: {a} (layer {layer(a)}) line {line} imports {b} (layer {layer(b)})")
