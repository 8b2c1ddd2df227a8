"""The dependency rule of README.md's "## Layout", checked on the source: every .py file's imports are
read with `ast` (nothing is imported), and every arrow against the rule is reported in one failure.

The rule: envs/ and cluster/ import nothing else of the project, and cluster/ nothing but Ray and the
standard library; hpt/ imports no simulator and, of generators/, only the dataset package; no import
cycle between the packages, and none between files.
"""
from __future__ import annotations

import ast
import os
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "generators", "evaluation", "hpt", "cluster", "farm")
SKIPPED_DIRS = {"out", "build", "__pycache__", "site-packages"}  # and every hidden folder (.venv*, .deps, .git)
SIMULATORS = {
    "dm_control", "gym", "gym_pusht", "gymnasium", "gymnasium_robotics", "mani_skill", "metaworld", "mujoco",
    "pinocchio", "pybullet", "pybullet_data", "pybullet_utils", "pymunk", "robosuite", "sapien",
}
CLUSTER_MAY_IMPORT = {"ray"}
HPT_MAY_IMPORT_OF_GENERATORS = "generators.dataset"

# Arrows against the rule that are still being removed, as `importer -> imported` (module names). The
# test fails on any arrow not listed here, and on any listed arrow that no longer exists.
KNOWN_VIOLATIONS: set[str] = set()


def source_files(root: Path = ROOT) -> list[Path]:
    """Every .py file of the project, outside virtual environments, dependencies and outputs."""
    found = []
    for folder, subfolders, names in os.walk(root):
        subfolders[:] = [d for d in subfolders if d not in SKIPPED_DIRS and not d.startswith(".")]
        found += [Path(folder) / n for n in names if n.endswith(".py")]
    return sorted(found)


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


class ImportGraph:
    """Which project module imports which (project or external top-level) name, from the AST alone."""

    def __init__(self, root: Path = ROOT) -> None:
        self.root = root
        self.files = {module_name(p, root): p for p in source_files(root)}
        self.edges: dict[str, set[str]] = defaultdict(set)  # module -> project modules it imports
        self.external: dict[str, set[str]] = defaultdict(set)  # module -> external top-level names
        for module, path in self.files.items():
            for target in self._imports(module, path):
                if target.split(".")[0] in PACKAGES or target in self.files:
                    resolved = self._resolve(target)
                    if resolved is not None and resolved != module:
                        self.edges[module].add(resolved)
                else:
                    self.external[module].add(target.split(".")[0])

    def _imports(self, module: str, path: Path) -> list[str]:
        """Dotted names `path` imports, at any depth (a function-level import is a dependency too)."""
        tree = ast.parse(path.read_text(), filename=str(path))
        package = module if _is_package(path) else module.rpartition(".")[0]
        names: list[str] = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names.extend(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                # `from a import b` imports the module a.b where one exists, else a name of a.
                names.extend(f"{base}.{alias.name}" if f"{base}.{alias.name}" in self.files else base
                             for alias in node.names)
        return names

    def _resolve(self, dotted: str) -> str | None:
        """The project module `dotted` names, or its nearest existing parent package."""
        parts = dotted.split(".")
        while parts:
            name = ".".join(parts)
            if name in self.files:
                return name
            parts.pop()
        return None

    def arrows(self):
        for importer, targets in self.edges.items():
            for target in targets:
                yield importer, target


def package_of(module: str) -> str:
    return module.split(".")[0]


def strongly_connected(nodes, edges) -> list[set[str]]:
    """Tarjan's strongly connected components with more than one member: the import cycles."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        work = [(v, iter(sorted(edges.get(v, ()))))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.add(w)
                        if w == node:
                            break
                    if len(component) > 1:
                        out.append(component)
            elif child not in index:
                index[child] = low[child] = counter[0]
                counter[0] += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(edges.get(child, ())))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def violations(graph: ImportGraph) -> dict[str, str]:
    """Every arrow against the rule, `importer -> imported`, with the rule it breaks."""
    found: dict[str, str] = {}
    ours = [(a, b) for a, b in graph.arrows() if package_of(a) in PACKAGES]
    for a, b in ours:
        pa, pb = package_of(a), package_of(b)
        if pa in ("envs", "cluster") and pb != pa:
            found[f"{a} -> {b}"] = f"{pa}/ imports nothing else of the project"
        if pa == "hpt" and pb == "generators" and not (b == HPT_MAY_IMPORT_OF_GENERATORS
                                                       or b.startswith(HPT_MAY_IMPORT_OF_GENERATORS + ".")):
            found[f"{a} -> {b}"] = "hpt/ imports nothing of generators/ but generators.dataset"
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    for module, names in graph.external.items():
        for name in names:
            if package_of(module) == "cluster" and name not in stdlib | CLUSTER_MAY_IMPORT:
                found[f"{module} -> {name}"] = "cluster/ imports only Ray and the standard library"
            if package_of(module) == "hpt" and name in SIMULATORS:
                found[f"{module} -> {name}"] = "hpt/ imports no simulator"
    package_edges: dict[str, set[str]] = defaultdict(set)
    for a, b in ours:
        if package_of(b) in PACKAGES and package_of(a) != package_of(b):
            package_edges[package_of(a)].add(package_of(b))
    for cycle in strongly_connected(PACKAGES, package_edges):
        label = " <-> ".join(sorted(cycle))
        for a, b in ours:
            if package_of(a) != package_of(b) and {package_of(a), package_of(b)} <= cycle:
                found.setdefault(f"{a} -> {b}", f"package cycle {label}")
    for cycle in strongly_connected(graph.files, graph.edges):
        label = " <-> ".join(sorted(cycle))
        for a, b in graph.arrows():
            if a in cycle and b in cycle:
                found.setdefault(f"{a} -> {b}", f"file cycle {label}")
    return found


def test_imports_follow_the_layering_rule():
    found = violations(ImportGraph())
    new = {arrow: rule for arrow, rule in found.items() if arrow not in KNOWN_VIOLATIONS}
    gone = KNOWN_VIOLATIONS - set(found)
    lines = [f"  {arrow}   ({rule})" for arrow, rule in sorted(new.items())]
    lines += [f"  {arrow}   (listed in KNOWN_VIOLATIONS but no longer imported: remove it from the set)"
              for arrow in sorted(gone)]
    assert not lines, "imports against the layering rule (README.md, ## Layout):\n" + "\n".join(lines)


def test_the_checker_sees_each_kind_of_violation(tmp_path):
    """A tree that breaks every rule once: the checker must name each arrow (it reads the AST only)."""
    files = {
        "envs/__init__.py": "",
        "envs/a.py": "from generators import b\n",
        "generators/__init__.py": "",
        "generators/b.py": "import evaluation.c\n",
        "generators/dataset.py": "",
        "evaluation/__init__.py": "",
        "evaluation/c.py": "def f():\n    from generators import b\n",
        "hpt/__init__.py": "",
        "hpt/d.py": "import mujoco\nfrom generators import b, dataset\nfrom . import e\n",
        "hpt/e.py": "from hpt.d import x\n",
        "cluster/__init__.py": "",
        "cluster/f.py": "import ray, os, numpy\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    found = violations(ImportGraph(tmp_path))
    assert set(found) == {
        "envs.a -> generators.b",
        "generators.b -> evaluation.c",
        "evaluation.c -> generators.b",
        "hpt.d -> mujoco",
        "hpt.d -> generators.b",
        "hpt.d -> hpt.e",
        "hpt.e -> hpt.d",
        "cluster.f -> numpy",
    }, found
    assert found["hpt.d -> generators.b"].startswith("hpt/ imports nothing of generators/")
    assert found["generators.b -> evaluation.c"].startswith("package cycle evaluation <-> generators")
    assert found["hpt.e -> hpt.d"].startswith("file cycle hpt.d <-> hpt.e")
