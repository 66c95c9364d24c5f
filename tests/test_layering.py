"""The tree imports downward only: no import circle under src/, module-level or inside functions, and the robot
runtime (msgs, sim, agent) never imports the workstation tools."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = ("dmarl_msgs_py", "dmarl_sim", "dmarl_agent", "dmarl_tools")


def module_imports() -> dict[str, set[str]]:
    """{module: project modules it imports anywhere in its body}."""
    modules = {}
    for pkg in PACKAGES:
        for path in sorted((SRC / pkg / pkg).rglob("*.py")):
            rel = path.relative_to(SRC / pkg).with_suffix("")
            modules[".".join(rel.parts).removesuffix(".__init__")] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*parent, *([base] if base else [])])
                targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            found |= {t for t in targets if t in modules and t != name}
        graph[name] = found
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_cycle_finder_finds_a_circle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_circle_under_src():
    graph = module_imports()
    assert len(graph) > 40
    assert find_cycle(graph) is None, f"import circle: {' -> '.join(find_cycle(graph))}"


@pytest.mark.parametrize("lower,upper", [("dmarl_msgs_py", "dmarl_sim"), ("dmarl_sim", "dmarl_agent"),
                                         ("dmarl_agent", "dmarl_tools"), ("dmarl_msgs_py", "dmarl_agent")])
def test_layers_import_downward(lower, upper):
    graph = module_imports()
    up = [(m, t) for m, targets in graph.items() if m.startswith(lower + ".") for t in targets
          if t.startswith(upper + ".") or t == upper]
    assert not up, f"{lower} imports {upper}: {up}"


def test_each_trainer_imports_the_shared_parts_not_the_other():
    graph = module_imports()
    assert "dmarl_agent.train_frontier" not in graph["dmarl_agent.train_primitive"]
    assert "dmarl_agent.train_primitive" not in graph["dmarl_agent.train_frontier"]
    for trainer in ("dmarl_agent.train_primitive", "dmarl_agent.train_frontier"):
        assert {"dmarl_agent.happo", "dmarl_agent.run", "dmarl_sim.rollout"} <= graph[trainer]
