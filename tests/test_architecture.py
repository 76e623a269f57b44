"""The package's layout rules (docs/architecture.md), checked on the source with `ast`.

- no module over 450 lines, no function body over 100 lines;
- no import cycle between modules, imports inside functions included;
- dependencies flow one way between the subpackages (the layer order below);
- no library error names a command-line flag: only `shimmy_jax.cli` speaks in flags;
- no folder holds a family of three or more modules by name prefix (`_sweep_args`, `_sweep_run`,
  `_sweep_result`): a family of modules is a folder (`simulation/sweep/`).
"""

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "shimmy_jax"
MAX_MODULE_LINES = 450
MAX_BODY_LINES = 100

# Lower layers first: a module may import its own layer and the layers before it. `plot` draws
# results read by attribute and imports no library type, so every layer above it may draw.
LAYERS = ["core", "plot", "models", "simulation", "analysis", "design", "studies", "cli"]
CORE = {"shimmy_jax._checks", "shimmy_jax._compile_log", "shimmy_jax._errors", "shimmy_jax._exported",
        "shimmy_jax._interrupts",
        "shimmy_jax._jit", "shimmy_jax._json", "shimmy_jax._version", "shimmy_jax._xla_flags"}


def _modules() -> dict[str, Path]:
    mods = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()
TREES = {name: ast.parse(path.read_text(encoding="utf-8")) for name, path in MODULES.items()}


def _imports(name: str) -> set[str]:
    """The shimmy_jax modules `name` imports anywhere in its body (functions included)."""
    package = name if MODULES[name].name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(TREES[name]):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                candidate = f"{module}.{alias.name}"
                found.add(candidate if candidate in MODULES else module)
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return {m for m in found if m in MODULES and m != name}


def _layer(name: str) -> str | None:
    """The layer of a module; None for the package itself (the public re-exports)."""
    if name == "shimmy_jax":
        return None
    if name in CORE:
        return "core"
    if name == "shimmy_jax.__main__":
        return "cli"
    return name.split(".")[1]


def test_every_module_belongs_to_a_layer():
    assert {_layer(m) for m in MODULES} - {None} <= set(LAYERS)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_length(name):
    lines = MODULES[name].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_MODULE_LINES, f"{name} has {lines} lines (at most {MAX_MODULE_LINES})"


def _body_lines(node) -> int:
    body = node.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        if len(body) == 1:
            return 0
        first = body[1]
    return node.end_lineno - first.lineno + 1


def test_function_bodies():
    long = [(f"{name}.{node.name}", _body_lines(node)) for name, tree in TREES.items() for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _body_lines(node) > MAX_BODY_LINES]
    assert long == [], f"function bodies over {MAX_BODY_LINES} lines (docstring excluded)"


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles a depth-first walk of `graph` meets, each as a path back to its start."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    cycles = []

    def visit(name, path):
        state[name] = 1
        for dep in sorted(graph.get(name, ())):
            if state.get(dep) == 1:
                cycles.append(path[path.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, path + [dep])
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    return cycles


def test_no_import_cycles():
    assert _cycles({name: _imports(name) for name in MODULES}) == []


def test_dependencies_flow_down_the_layers():
    upward = []
    for name in MODULES:
        here = _layer(name)
        if here is None:
            continue
        for dep in _imports(name):
            there = _layer(dep)
            if there is None:
                if here not in ("studies", "cli"):  # the public API is for the faces only
                    upward.append((name, dep))
            elif LAYERS.index(there) > LAYERS.index(here):
                upward.append((name, dep))
    assert upward == []


FLAG = re.compile(r"(?:^|[\s`'\"(])--[a-z][a-z0-9-]*")


def test_library_errors_name_library_arguments():
    """No string in a `raise` outside `shimmy_jax.cli` names a flag: the command line translates."""
    found = []
    for name, tree in TREES.items():
        if _layer(name) == "cli":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) and node.exc is not None:
                for sub in ast.walk(node.exc):
                    if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and FLAG.search(sub.value):
                        found.append((name, node.lineno, sub.value))
    assert found == []


MAX_FAMILY = 2


def _prefix_families(names: list[str]) -> dict[str, list[str]]:
    """The module names of one folder grouped by their first word (`_risk_stats` -> `risk`), larger groups only."""
    groups: dict[str, list[str]] = {}
    for name in names:
        groups.setdefault(name.lstrip("_").split("_")[0], []).append(name)
    return {word: sorted(members) for word, members in groups.items() if len(members) > MAX_FAMILY}


def test_no_folder_holds_a_prefix_family():
    """A family of three or more modules lives in a folder of its own, named for what it is."""
    folders: dict[Path, list[str]] = {}
    for path in MODULES.values():
        if path.name != "__init__.py":
            folders.setdefault(path.parent, []).append(path.stem)
    found = {str(folder.relative_to(PACKAGE.parent)): fam for folder, names in folders.items()
             if (fam := _prefix_families(names))}
    assert found == {}


def test_the_checks_see_a_cycle_and_a_flag():
    """The checks above find what they look for, on fabricated input."""
    assert _prefix_families(["_sweep", "_sweep_args", "_sweep_run", "_store"]) == {
        "sweep": ["_sweep", "_sweep_args", "_sweep_run"]}
    assert _prefix_families(["_risk", "_risk_stats", "_rollout_tuning", "_robust"]) == {}
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert FLAG.search("use --set K=V") and FLAG.search("(--params)") and not FLAG.search("x --> y")
    assert not FLAG.search("a - b") and not FLAG.search("1e--3")
    assert _imports("shimmy_jax.cli") >= {"shimmy_jax.cli._common", "shimmy_jax._interrupts"}


BENCHMARKS = PACKAGE.parent / "benchmarks"


def test_benchmarks_share_a_module_and_never_import_each_other():
    """A benchmark script imports the shared modules (`_name.py`) and the baselines it measures against, never
    a script that imports it back, directly or round a loop."""
    scripts = {p.stem: ast.parse(p.read_text(encoding="utf-8")) for p in sorted(BENCHMARKS.glob("*.py"))}
    graph = {}
    for name, tree in scripts.items():
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                found.add(node.module.split(".")[0])
            elif isinstance(node, ast.Import):
                found |= {alias.name.split(".")[0] for alias in node.names}
        graph[name] = {m for m in found if m in scripts and m != name}
    assert "_standard" in scripts and any("_standard" in deps for deps in graph.values())
    assert _cycles(graph) == []
