"""The package's import graph: no cycle, and the core never reaches up to the application.

Every module of ``src/phasepose`` is parsed with :mod:`ast` (not imported),
and every ``import`` statement counts, at module level or inside a function:
a function-level import is still a dependency, only a later one.  Only the
imports under ``if TYPE_CHECKING:``, which never run, are left out.
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"
PACKAGE = "phasepose"

#: The measurement itself: it must stand on its own.
CORE = ("target", "sequence", "pose", "model", "phase", "decoding", "stages", "config",
        "measurement", "detector", "dotprofile", "bias", "periodic", "stack")
#: What is built on the core: commands, campaigns, experiments, pictures, the simulator.
APPLICATION = ("cli", "campaign", "experiments", "plots", "simulator", "tables", "parallel",
               "bench", "runners")


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted((SRC / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute name of ``from ... import`` in ``module``."""
    if node.level == 0:
        return node.module or ""
    is_package = MODULES[module].name == "__init__.py"
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _owner(name: str) -> str | None:
    """The phasepose module that ``name`` (a module or a name in one) is."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports(module: str) -> set[str]:
    """The phasepose modules that ``module`` imports, anywhere in its text."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"), str(MODULES[module]))
    typing_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) \
                and node.test.id == "TYPE_CHECKING":
            typing_only.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node)
            # "from . import x" imports the module x when there is one.
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                     for a in node.names]
        else:
            continue
        for name in names:
            owner = _owner(name)
            if owner is not None and owner != module and owner.split(".")[0] == PACKAGE:
                found.add(owner)
    return found


GRAPH = {m: imports(m) for m in MODULES}


def _cycles(graph) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _kind(module: str, names) -> bool:
    short = module.split(".", 1)[1] if "." in module else ""
    return any(short == n or short.startswith(n + ".") or short.startswith(n + "_")
               for n in names)


def test_the_graph_is_read():
    """The parser sees the imports that are there (so that the tests below can fail)."""
    assert "phasepose.campaign.run" in MODULES and "phasepose.experiments.runner" in MODULES
    assert "phasepose.detector" in GRAPH["phasepose.campaign.run"] or \
        "phasepose.runners" in GRAPH["phasepose.campaign.run"]
    assert "phasepose.experiments.runner" in GRAPH["phasepose.experiments.occlusion"]
    assert "phasepose.sequence" in GRAPH["phasepose.target"]
    # A function-level import counts: cli imports campaign only inside _cmd_measure.
    assert "phasepose.campaign" in GRAPH["phasepose.cli"]
    # The cycle finder finds a cycle when there is one.
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle():
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _kind(m, CORE)))
def test_core_modules_do_not_import_the_application(module):
    bad = sorted(m for m in GRAPH[module] if _kind(m, APPLICATION))
    assert not bad, f"{module} imports {', '.join(bad)}"
