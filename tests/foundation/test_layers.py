"""The import structure (docs/spec.md, "Layers"): core's layers import downwards only, core never imports app, the
planners know no network type, and the job modules import each other in no circle. Every import counts, at module
level or inside a function (the same rule as ``shared/tools/import-graph.py``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: core's layers, lowest first; a module may import its own layer and the ones before it.
LAYERS: list[tuple[str, ...]] = [
    ("core.state", "core.version", "core.progress", "core.signals", "core.resample", "core"),
    ("core.physics",),
    ("core.plants",),
    ("core.data",),
    ("core.learning",),
    ("core.control",),
    ("core.hardware",),
    ("core.experiments",),
]

#: Pairs that the layer order allows but the design forbids: a planner works over any batched one-step model.
FORBIDDEN = [("core.control", "core.learning")]


def _modules(pkg: str) -> dict[str, Path]:
    out = {}
    for f in (ROOT / pkg).rglob("*.py"):
        parts = list(f.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


KNOWN = {**_modules("core"), **_modules("app")}


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    is_pkg = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([node.module] if node.module else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for t in targets:
            while t and t not in KNOWN:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.append((t, node.lineno))
    return found


def _layer(module: str) -> int:
    best, best_len = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best_len:
                best, best_len = i, len(p)
    return best


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def test_every_core_module_has_a_layer() -> None:
    assert [m for m in KNOWN if m.startswith("core") and _layer(m) < 0] == []


def test_core_imports_only_downwards_and_never_app() -> None:
    bad = []
    for name, path in KNOWN.items():
        if not name.startswith("core"):
            continue
        for target, line in _imports(name, path):
            rel = path.relative_to(ROOT)
            if target.startswith("app"):
                bad.append(f"{rel}:{line} {name} -> {target} (core imports app)")
            elif target.startswith("core") and _layer(target) > _layer(name):
                bad.append(f"{rel}:{line} {name} -> {target} (upwards)")
            elif any(_under(name, a) and _under(target, b) for a, b in FORBIDDEN):
                bad.append(f"{rel}:{line} {name} -> {target} (forbidden)")
    assert bad == []


def _circles(prefix: str) -> list[list[str]]:
    graph = {
        n: {t for t, _ in _imports(n, p) if t.startswith(prefix)}
        for n, p in KNOWN.items()
        if n.startswith(prefix)
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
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


@pytest.mark.parametrize("prefix", ["core", "app"])
def test_no_import_circle(prefix: str) -> None:
    assert _circles(prefix) == []


def test_one_plant_dispatch_one_model_loader_one_closed_loop() -> None:
    """The plant kinds are dispatched in the registry only; models load in the loader only; the closed loop is
    assembled in run_experiment only (outside tests, benchmarks of the loop itself, and the runner)."""

    def calls(tree: ast.AST) -> set[str]:
        out = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                f = node.func
                out.add(f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else "")
        return out

    called = {
        str(p.relative_to(ROOT)): calls(ast.parse(p.read_text(encoding="utf-8")))
        for pkg in ("core", "app")
        for p in (ROOT / pkg).rglob("*.py")
    }

    def users(function: str) -> set[str]:
        return {f for f, names in called.items() if function in names}

    assert users("register_plant") <= {
        "core/plants/registry.py",
        "core/plants/__init__.py",
        "core/learning/plant.py",
        "core/hardware/spec.py",
    }
    assert users("run_closed_loop") <= {
        "core/experiments/runner.py",
        "core/experiments/run.py",
        "core/experiments/bench_hardware.py",
        "core/experiments/bench_loop.py",
        "app/live/bench.py",
    }
    assert {f for f in users("load_bundle") if not f.startswith("core/learning/")} == set()
