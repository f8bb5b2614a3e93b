"""The packages' import structure (issue 16): every import, at module level or inside a
function, goes down the layers, never up, and no module imports one that imports it back.

Layers, low to high: ``protocol`` (the wire contract) and ``calib`` (pure math); ``drivers``
(hardware); ``config`` (the robot configuration, which every layer above reads); ``daemon``
(the services), ``simulators`` (the hardware's other side) and ``workstation`` (a client),
which must not import one another; ``client`` (the command line, the demo: the assembly that
may import everything). The arrows still to remove are listed in
KNOWN: a new upward arrow fails this test, and so does a listed one that is gone (so the list
only shrinks)."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (
    "protocol", "calib", "drivers", "config", "daemon", "simulators", "workstation", "client",
)

ALLOWED: dict[str, set[str]] = {
    "protocol": set(),
    "calib": set(),
    "drivers": {"protocol", "calib"},
    "config": {"protocol", "calib", "drivers"},
    "daemon": {"protocol", "calib", "drivers", "config"},
    "simulators": {"protocol", "calib", "drivers", "config"},
    "workstation": {"protocol", "calib", "drivers", "config"},
    "client": {"protocol", "calib", "drivers", "config", "daemon", "simulators", "workstation"},
}

KNOWN: dict[tuple[str, str], set[str]] = {}


def _imports() -> dict[str, set[str]]:
    """module -> the first-party modules it imports (anywhere in it)."""
    out: dict[str, set[str]] = defaultdict(set)
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            mod = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                names: list[str] = []
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                for n in names:
                    if n.split(".")[0] in PACKAGES:
                        out[mod].add(n)
    return out


def test_no_upward_import() -> None:
    found: dict[tuple[str, str], set[str]] = defaultdict(set)
    for mod, targets in _imports().items():
        pkg = mod.split(".")[0]
        for t in targets:
            tp = t.split(".")[0]
            if tp != pkg and tp not in ALLOWED[pkg]:
                found[(pkg, tp)].add(mod)
    new = {k: sorted(v - KNOWN.get(k, set())) for k, v in found.items()
           if v - KNOWN.get(k, set())}
    assert not new, f"upward imports (package -> package: modules): {new}"
    gone = {k: sorted(v - found.get(k, set())) for k, v in KNOWN.items()
            if v - found.get(k, set())}
    assert not gone, f"fixed, remove from KNOWN: {gone}"


def test_no_import_circle_between_modules() -> None:
    imports = _imports()
    modules = set(imports)

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {m: {r for t in ts if (r := resolve(t)) and r != m} for m, ts in imports.items()}
    # a package's __init__ re-exporting its modules is not a circle of meaning: drop the edge
    # from a module to its own package
    for m in graph:
        graph[m] = {t for t in graph[m] if not m.startswith(t + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                cycles.append([*stack[stack.index(t):], t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles[:5])


def test_only_the_assembly_puts_services_and_simulators_together() -> None:
    """client/stack.py is the one module that starts a service on simulated hardware: no other
    module of the packages imports both a service and a simulator."""
    services = ("daemon.robot.service", "daemon.guidance.service", "daemon.launch")
    both = sorted(
        mod for mod, targets in _imports().items()
        if any(t.startswith(services) for t in targets)
        and any(t.split(".")[0] == "simulators" for t in targets)
    )
    assert both == ["client.stack"], both
