"""The package's structure (issue 47): its modules import one another without a cycle, so every
module sits on a floor above everything it imports, and the plotting module imports nothing of
the command line.  Read from the source's import statements (no module is run)."""
import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(ROOT, "ceil_jax")


def _imports() -> dict:
    """{module: the package modules it imports} (``from . import x``, ``from .x import y``,
    ``import ceil_jax.x``, ``from ceil_jax import x``; inside functions too)."""
    modules = {f[:-3] for f in os.listdir(PACKAGE) if f.endswith(".py") and f != "__init__.py"}
    graph = {}
    for m in sorted(modules):
        tree = ast.parse(open(os.path.join(PACKAGE, m + ".py")).read())
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1 and node.module is None or node.module == "ceil_jax":
                    found |= {a.name for a in node.names}
                elif node.level == 1 or (node.module or "").startswith("ceil_jax."):
                    found.add((node.module or "").split(".")[-1])
            elif isinstance(node, ast.Import):
                found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("ceil_jax.")}
        graph[m] = found & modules - {m}
    return graph


def _cycle(graph: dict) -> list | None:
    """One import cycle of ``graph`` as a list of modules, or None (depth-first search)."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        state[m] = "done"
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_search_finds_a_cycle_where_there_is_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_package_has_no_import_cycle_and_plotting_is_below_the_command_line():
    graph = _imports()
    assert {"config", "protocol", "experiment", "cli", "plotting"} <= set(graph)
    assert "plotting" in graph["experiment"] and "config" in graph["protocol"]  # (the scan sees imports)
    assert _cycle(graph) is None, _cycle(graph)
    assert not graph["plotting"] & {"experiment", "cli", "run_folder"}
