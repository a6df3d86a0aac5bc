"""The package's shape: one import package, imports running one way (no cycle, no layer importing
a layer above it), modules and functions of a size a reader can hold, and a wheel that installs
lightbake alone."""

from __future__ import annotations

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import lightbake

ROOT = Path(__file__).resolve().parents[1]
# Bottom up: a module may import its own layer and those below it, never one above.
LAYERS = {"core": 0, "io": 1, "rays": 2, "stages": 3, "run": 4, "cli": 5}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 120


def _modules() -> dict:
    """{dotted name: source path} of every module of the installed lightbake package."""
    import importlib
    import pkgutil
    out = {"lightbake": Path(lightbake.__file__)}
    # cli, viewer and fixtures come from folders of their own (pyproject's package-dir), which an
    # editable install does not put on lightbake.__path__: walk each package from its own.
    for package in ("lightbake", "lightbake.cli", "lightbake.viewer", "lightbake.fixtures"):
        pkg = importlib.import_module(package)
        out[package] = Path(pkg.__file__)
        for info in pkgutil.walk_packages(pkg.__path__, package + "."):
            spec = info.module_finder.find_spec(info.name)
            if spec is not None and spec.origin and spec.origin.endswith(".py"):
                out[info.name] = Path(spec.origin)
    return out


def _imports(name: str, path: Path, modules: dict) -> set:
    """The lightbake modules that module `name` imports anywhere in its body (functions included:
    an import moved into a function to dodge a cycle is still a cycle)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # an attribute of a module: the module
                t = t.rpartition(".")[0]
            if t.startswith("lightbake") and t != name:
                found.add(t)
    return found


def _graph() -> dict:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def _layer(name: str):
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    assert _cycles(_graph()) == []


def test_imports_run_one_way_down_the_layers():
    wrong = []
    for name, targets in _graph().items():
        here = _layer(name)
        for t in targets:
            there = _layer(t)
            if here == "viewer":  # reads only the files a bake wrote: nothing of the baker
                ok = there == "viewer"
            elif here == "fixtures":  # scenes are written with the glTF writer, nothing above it
                ok = there in ("fixtures", "core", "io")
            elif here in LAYERS:
                ok = there in ("viewer", "fixtures") and here == "cli" or LAYERS.get(there, 99) <= LAYERS[here]
            else:
                ok = True  # lightbake itself, __main__
            if not ok:
                wrong.append(f"{name} imports {t}")
    assert wrong == []


def test_every_layer_is_there_and_the_graph_sees_imports():
    graph = _graph()
    assert {_layer(n) for n in graph} >= set(LAYERS) | {"viewer", "fixtures"}
    assert "lightbake.stages.gather" in graph["lightbake.run.bake"]
    assert "lightbake.core.data" in graph["lightbake.stages.gather"]


def test_modules_and_functions_stay_small():
    too_long = []
    for name, path in _modules().items():
        src = path.read_text()
        if len(src.splitlines()) > MAX_MODULE_LINES:
            too_long.append(f"{name}: {len(src.splitlines())} lines")
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    too_long.append(f"{name}.{node.name}: {n} lines")
    assert too_long == []


def test_importing_the_viewer_or_the_package_loads_no_baker_module():
    code = ("import sys, lightbake, lightbake.viewer.scene, lightbake.viewer.render\n"
            "print(sorted(m for m in sys.modules if m.startswith('lightbake')))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert eval(loaded) == ["lightbake", "lightbake.viewer", "lightbake.viewer.filters", "lightbake.viewer.gltf_file",
                            "lightbake.viewer.lights", "lightbake.viewer.render", "lightbake.viewer.scene"]


def test_public_api_and_python_m():
    from lightbake import BakeError, Settings, bake
    assert callable(bake) and Settings().quality == "medium" and issubclass(BakeError, Exception)
    r = subprocess.run([sys.executable, "-m", "lightbake", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "bake" in r.stdout


@pytest.mark.slow
def test_the_wheel_holds_lightbake_alone(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(tmp_path), str(ROOT)], check=True, capture_output=True)
    wheel = next(tmp_path.glob("lightbake-*.whl"))
    tops = {n.split("/")[0] for n in zipfile.ZipFile(wheel).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"lightbake"}
    names = zipfile.ZipFile(wheel).namelist()
    assert "lightbake/fixtures/cornell_box.glb" in names and "lightbake/fixtures/blender/lights/point_spec.glb" in names
    assert "lightbake/stages/gather.py" in names and "lightbake/cli/main.py" in names


def test_no_python_module_imports_the_engine_integrations():
    """integrations/ (the three.js and Babylon.js plugins; later a Blender add-on, Blender Python)
    is for engines to read: no lightbake module comes from there, none imports a module of it or
    reaches it by path, and the wheel's package map does not point into it."""
    integrations = ROOT / "integrations"
    modules = _modules()
    inside = [name for name, path in modules.items() if integrations in path.resolve().parents]
    reaching = []
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                targets = [node.module or ""]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "integrations" in node.value:
                targets = ["integrations"]
            if any(t == "integrations" or t.startswith("integrations.") for t in targets):
                reaching.append(f"{name}:{node.lineno}")
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert inside == [] and reaching == [] and '"integrations' not in pyproject
    # and the rule can fail: a module that imports it is seen
    probe = ast.parse("from integrations.three import x")
    assert any(isinstance(n, ast.ImportFrom) and n.module.startswith("integrations") for n in ast.walk(probe))
