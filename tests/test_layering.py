"""The tree imports downward only: no import circle under src/, module-level or inside functions; a package imports
only the packages below it (core < msgs < sim, agent < train, bringup < tools), and the robot's package none of the
world's, the trainer's or the bringup's."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGES = ("dmarl_core", "dmarl_msgs_py", "dmarl_sim", "dmarl_agent", "dmarl_train", "dmarl_bringup", "dmarl_tools")
ALLOWED = {  # package: the project packages it may import
    "dmarl_core": set(),
    "dmarl_msgs_py": {"dmarl_core"},
    "dmarl_sim": {"dmarl_core", "dmarl_msgs_py"},
    "dmarl_agent": {"dmarl_core", "dmarl_msgs_py"},
    "dmarl_train": {"dmarl_core", "dmarl_msgs_py", "dmarl_sim", "dmarl_agent"},
    "dmarl_bringup": {"dmarl_core", "dmarl_msgs_py", "dmarl_sim", "dmarl_agent"},
    "dmarl_tools": set(PACKAGES) - {"dmarl_tools"},
}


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


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_imports_only_the_packages_below_it(package):
    graph = module_imports()
    wrong = sorted((m, t) for m, targets in graph.items() if m.split(".")[0] == package for t in targets
                   if t.split(".")[0] not in ALLOWED[package] | {package})
    assert not wrong, f"{package} imports what it must not: {wrong}"


def test_each_trainer_imports_the_shared_parts_not_the_other():
    graph = module_imports()
    assert "dmarl_train.train_frontier" not in graph["dmarl_train.train_primitive"]
    assert "dmarl_train.train_primitive" not in graph["dmarl_train.train_frontier"]
    for trainer in ("dmarl_train.train_primitive", "dmarl_train.train_frontier"):
        assert {"dmarl_train.happo", "dmarl_train.run"} <= graph[trainer]
        assert "dmarl_sim.rollout" in closure(graph, trainer)  # the one rollout loop, directly or through a learner
    # the frontier trainer's learners, each in a module of its own
    learners = {"dmarl_train.imitation", "dmarl_train.es", "dmarl_train.frontier_rollout"}
    assert learners <= graph["dmarl_train.train_frontier"]


ROBOT_FORBIDDEN = ("dmarl_sim", "dmarl_train", "dmarl_bringup", "dmarl_tools", "ray", "tensorboard", "pettingzoo",
                   "gymnasium", "matplotlib", "pytest", "colcon", "ruff")


def closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for nxt in graph[todo.pop()] - seen:
            seen.add(nxt)
            todo.append(nxt)
    return seen


@pytest.fixture(scope="module")
def agent_import() -> tuple[set[str], set[str]]:
    """What a fresh interpreter holds once the agent executable's modules are imported: every module, and the
    modules that importing them added (not what the interpreter's .pth files load)."""
    code = ("import sys; before = set(sys.modules); "
            "import dmarl_agent.agent_node, dmarl_agent.policy, dmarl_agent.frontier_scan; "
            "print(' '.join(sorted(sys.modules))); print(' '.join(sorted(set(sys.modules) - before)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    every, added = done.stdout.splitlines()
    return set(every.split()), set(added.split())


def test_the_agent_executable_imports_nothing_of_the_world_the_trainer_or_the_workstation(agent_import):
    """The console script `dmarl_agent` runs dmarl_agent.agent_node:main; every project module it can reach (lazy
    imports included) and every module loaded once it is imported stay out of ROBOT_FORBIDDEN."""
    setup = (SRC / "dmarl_agent" / "setup.py").read_text()
    assert '"dmarl_agent = dmarl_agent.agent_node:main"' in setup
    reached = closure(module_imports(), "dmarl_agent.agent_node")
    assert {"dmarl_agent.policy", "dmarl_agent.frontier_scan", "dmarl_core.masks"} <= reached
    assert not [m for m in reached if m.split(".")[0] in ROBOT_FORBIDDEN], sorted(reached)
    loaded = {m.split(".")[0] for m in agent_import[0]}
    assert {"rclpy", "torch", "numba"} <= loaded and not loaded & set(ROBOT_FORBIDDEN), sorted(loaded)


def pinned(path: Path) -> set[str]:
    """The distributions a requirements file pins, following `-r`."""
    names: set[str] = set()
    for line in path.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line.startswith("-r "):
            names |= pinned(path.parent / line[3:].strip())
        elif line:
            names.add(canonical(line.split("==")[0]))
    return names


def canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def installed_closure(names: set[str]) -> set[str]:
    """The distributions `names` need when installed: themselves and their requirements (no extras), transitively."""
    import re
    from importlib import metadata

    seen, todo = set(), list(names)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        for req in requires:
            if "extra ==" not in req:
                todo.append(canonical(re.split(r"[ ;<>=!~\[(]", req, maxsplit=1)[0]))
    return seen


def test_a_robot_install_pulls_what_the_agent_imports_and_nothing_of_the_workstation(agent_import):
    """requirements/robot.txt (what the agent package and what it imports need) installs every distribution the
    agent executable loads, and none of Ray, TensorBoard, the test and build tools, or the world's."""
    from importlib import metadata

    robot = installed_closure(pinned(ROOT / "requirements" / "robot.txt"))
    assert not robot & {"ray", "tensorboard", "pytest", "ruff", "colcon-core", "mypy", "matplotlib", "pettingzoo",
                        "gymnasium", "hypothesis"}, sorted(robot)
    owners = metadata.packages_distributions()
    loaded = {m.split(".")[0] for m in agent_import[1]} & set(owners)
    loaded.discard("coverage")  # numba imports it when it is there (the test tools bring it), and runs without it
    project = {canonical(p) for p in PACKAGES}
    missing = [m for m in sorted(loaded) if not {canonical(d) for d in owners[m]} & (robot | project)]
    assert not missing, f"the agent loads modules that requirements/robot.txt does not install: {missing}"
    assert {"torch", "rclpy", "numba"} <= loaded and "dmarl_sim" not in loaded
