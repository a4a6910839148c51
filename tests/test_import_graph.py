"""The module import graph of chainwatch has no cycle, and no module imports a chainwatch module
inside a function (which would hide a cycle) except the optional-extra loaders listed here.

The graph is read from the source with :mod:`ast`: every ``import`` and ``from ... import`` of a
chainwatch module is an edge, at the top of a module or inside a function (blocks under
``if TYPE_CHECKING:`` are not run and are left out).  A name taken from a package's lazy
exports (its ``_EXPORTS`` table, imported on first use) is an edge to the module that defines
it, and a ``"chainwatch.module:attr"`` string (the command line's lazy commands) is an edge to
that module, since both are imported at run time too.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "chainwatch"

#: Function-local imports of chainwatch modules that load an optional extra (a dependency
#: outside the core install of pyproject.toml), as (importing module, imported module) ->
#: reason.  The core install has every dependency the package imports today, so none.
OPTIONAL_EXTRA_LOADERS: dict[tuple[str, str], str] = {
    ("chainwatch.monitor.service", "chainwatch.monitor.broker"): "amqtt, of the [live] extra",
    ("chainwatch.monitor.service", "chainwatch.monitor.dashboard"):
        "starlette and uvicorn, of the [live] extra",
    ("chainwatch.monitor.service", "chainwatch.monitor.metrics"):
        "prometheus-client, of the [live] extra",
    ("chainwatch.monitor.service", "chainwatch.monitor.mqtt"): "paho-mqtt, of the [live] extra",
    ("chainwatch.monitor.commands", "chainwatch.monitor.replay"):
        "paho-mqtt, of the [live] extra",
    ("chainwatch.monitor.service", "chainwatch.monitor.opcua"):
        "asyncua, of the [live] extra (only for a conveyor whose source is 'opcua')",
    ("chainwatch.monitor.commands", "chainwatch.monitor.opcua_server"):
        "asyncua, of the [live] extra",
}

#: The layers of the detection package, lowest first: a module imports only modules of its own
#: layer or below (``chainwatch.detection`` itself, the package's lazy names, is left out).
DETECTION_LAYERS = {
    # residual streams, and the plain data every layer passes on (settings, alarms); the
    # compiled loops of the streamed run
    "residuals": 0, "streams": 0, "settings": 0, "alarms": 0, "kernels": 0,
    # test statistics: the hypothesis bank's GLR fits, the baselines' rules
    "bank": 1, "baselines": 1,
    # classification and sensor health (the helpers; the decisions are the detector's)
    "classify": 2,
    # calibration: thresholds, the prototype runs it needs, the model's bank, the limits of a
    # calibrated bank
    "calibration": 3, "training": 3, "model_bank": 3, "limits": 3,
    # the detector's streaming run (its state and buffers), and the detector
    "stream": 3, "detector": 4,
    # services: a calibrated detector prepared and run; the user's lines on it
    "service": 5, "default_calibration": 5, "notes": 5,
    "campaign": 6, "reproduce": 6,
    # command line
    "commands": 7, "cli": 7,
}

LAZY_TARGET = re.compile(rf"^({PACKAGE}(?:\.\w+)*):\w+$")


def _modules(src: Path) -> dict[str, Path]:
    mods = {}
    for path in sorted((src / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _is_type_checking(node: ast.AST) -> bool:
    if not isinstance(node, ast.If):
        return False
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _lazy_exports(path: Path) -> dict[str, str]:
    """A package's ``_EXPORTS`` table (name -> defining module), {} without one."""
    for node in ast.parse(path.read_text()).body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1
                and isinstance(node.targets[0], ast.Name) and node.targets[0].id == "_EXPORTS"):
            return ast.literal_eval(node.value)
    return {}


def _graph(src: Path = SRC) -> tuple[dict[str, set[str]], list[tuple[str, str, int]]]:
    """(edges module -> imported chainwatch modules, function-local imports as (module,
    imported module, line)) of the package under ``src``."""
    mods = _modules(src)
    exports = {m: _lazy_exports(p) for m, p in mods.items() if p.name == "__init__.py"}
    edges: dict[str, set[str]] = {m: set() for m in mods}
    local: list[tuple[str, str, int]] = []

    def targets(node: ast.Import | ast.ImportFrom, mod: str, is_pkg: bool) -> set[str]:
        if isinstance(node, ast.Import):
            return {a.name for a in node.names if a.name in mods}
        base = node.module or ""
        if node.level:
            parts = mod.split(".") if is_pkg else mod.split(".")[:-1]
            parts = parts[:len(parts) - (node.level - 1)]
            base = ".".join(parts + ([base] if base else []))
        out = set()
        for a in node.names:
            if f"{base}.{a.name}" in mods:
                out.add(f"{base}.{a.name}")
            elif a.name in exports.get(base, {}):
                out.add(exports[base][a.name])
            elif base in mods:
                out.add(base)
        return out

    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"

        def visit(node: ast.AST, in_function: bool, mod=mod, is_pkg=is_pkg) -> None:
            for child in ast.iter_child_nodes(node):
                if _is_type_checking(child):
                    continue
                inside = in_function or isinstance(child, (ast.FunctionDef,
                                                           ast.AsyncFunctionDef, ast.Lambda))
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    for t in targets(child, mod, is_pkg):
                        edges[mod].add(t)
                        if inside:
                            local.append((mod, t, child.lineno))
                elif isinstance(child, ast.Constant) and isinstance(child.value, str):
                    m = LAZY_TARGET.match(child.value)
                    if m and m.group(1) in mods:
                        edges[mod].add(m.group(1))
                visit(child, inside)

        visit(ast.parse(path.read_text()), False)
        edges[mod].discard(mod)
    return edges, local


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each a cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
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
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


@pytest.fixture(scope="module")
def graph():
    return _graph()


def test_no_import_cycle(graph):
    edges, _ = graph
    assert _cycles(edges) == []


def test_detection_arrows_point_down(graph):
    edges, _ = graph
    pkg = f"{PACKAGE}.detection."

    def layer(m: str) -> int:  # a subpackage's modules are in its layer
        return DETECTION_LAYERS[m[len(pkg):].split(".")[0]]

    mods = sorted(m for m in edges if m.startswith(pkg))
    assert {m[len(pkg):].split(".")[0] for m in mods} == set(DETECTION_LAYERS), \
        "place every detection module in a layer"
    up = [f"{m} (layer {layer(m)}) imports {t} (layer {layer(t)})"
          for m in mods for t in sorted(x for x in edges[m] if x.startswith(pkg))
          if layer(t) > layer(m)]
    assert up == []


def test_no_function_local_package_import(graph):
    _, local = graph
    hidden = [f"{m} imports {t} inside a function (line {line})" for m, t, line in local
              if (m, t) not in OPTIONAL_EXTRA_LOADERS]
    assert hidden == []


def test_allow_list_names_real_imports(graph):
    _, local = graph
    seen = {(m, t) for m, t, _ in local}
    assert set(OPTIONAL_EXTRA_LOADERS) <= seen


def test_the_reader_finds_hidden_edges(tmp_path):
    """On a small package: a cycle closed by a function-local import of a lazily exported
    name is found, a ``TYPE_CHECKING`` import is no edge, a lazy command string is one; else
    the tests above could not fail."""
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    (pkg / "__init__.py").write_text('_EXPORTS = {"thing": "chainwatch.b"}\n')
    (pkg / "a.py").write_text("def f():\n    from chainwatch import thing\n    return thing\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\n\nfrom chainwatch.a import f\n"
                              "\nif TYPE_CHECKING:\n    from chainwatch.c import C\n\nthing = f\n")
    (pkg / "c.py").write_text("from chainwatch.b import thing\n\nC = thing\n")
    (pkg / "d.py").write_text('TARGET = "chainwatch.c:C"\n')
    edges, local = _graph(tmp_path)
    assert local == [("chainwatch.a", "chainwatch.b", 2)]
    assert _cycles(edges) == [["chainwatch.a", "chainwatch.b"]]
    assert edges["chainwatch.b"] == {"chainwatch.a"}
    assert edges["chainwatch.d"] == {"chainwatch.c"}


def test_the_graph_holds_the_lazy_command_line(graph):
    edges, _ = graph
    assert "chainwatch.detection.cli" in edges["chainwatch.cli"]
    assert "chainwatch.detection.commands.detect" in edges["chainwatch.detection.cli"]
    assert "chainwatch.detection.service" in edges["chainwatch.detection.commands.detect"]
