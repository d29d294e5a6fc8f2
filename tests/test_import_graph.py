"""Imports run one way, drawn from the code: tactile_bayes <- envs <- agents <- analysis <- paper_figures.

Every ``.py`` file of the five packages is parsed with :mod:`ast`; every ``import`` and ``from ... import``
counts, at module level or inside a function (lazy imports included), relative ones resolved. An import
of ``a.b`` is an edge to module ``a.b``; ``from a import b`` is an edge to ``a.b`` where that is a module,
else to ``a``. Asserted: no circle among modules, no package importing a later one, ``agents`` never
importing ``analysis``, and the agent files never importing each other (``ppo_predict``, a configuration
of ``ppo_belief``, excepted). Imports by string (``importlib.import_module``, gymnasium entry points)
are not seen.
"""

from __future__ import annotations

import ast
from pathlib import Path

from agents.registry import AGENTS

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("tactile_bayes", "envs", "agents", "analysis", "paper_figures")
AGENT_FILES = {f"agents.{name.replace('-', '_')}" for name in AGENTS}
ALLOWED_AGENT_IMPORTS = {("agents.ppo_predict", "agents.ppo_belief")}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for top in LAYERS for p in sorted((ROOT / top).rglob("*.py"))}


def import_graph() -> dict[str, set[str]]:
    """``{module: modules of the five packages it imports}``."""
    known = modules()
    graph: dict[str, set[str]] = {}
    for name, path in known.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in known:  # `import a.b.c` of a name inside a module: its module
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges.add(t)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer(module: str) -> int:
    return LAYERS.index(module.split(".")[0])


def test_the_graph_is_read_from_the_code():
    graph = import_graph()
    assert len(graph) > 60
    assert "agents.ppo_core" in graph["agents.ppo_belief"]
    assert "agents.ppo_belief" in graph["agents.evaluation"]  # a lazy import, inside a function
    assert "envs.core.registry" in graph["envs.core.make"]  # a relative one


def test_no_circle_anywhere():
    assert cycles(import_graph()) == []


def test_no_package_imports_a_later_one():
    upward = sorted((m, t) for m, targets in import_graph().items() for t in targets if layer(t) > layer(m))
    assert upward == [], f"imports against {' <- '.join(LAYERS)}: {upward}"


def test_agents_never_import_analysis_nor_each_other():
    graph = import_graph()
    to_analysis = sorted((m, t) for m, ts in graph.items() if m.startswith("agents") for t in ts
                         if t.startswith("analysis"))  # fmt: skip
    assert to_analysis == []
    between = {(m, t) for m in AGENT_FILES for t in graph[m] if t in AGENT_FILES}
    assert between == ALLOWED_AGENT_IMPORTS
