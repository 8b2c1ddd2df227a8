"""The report's formats on records written by the results store: the import shape of its modules, the
HTML page's scaled view (suite summaries, policy x env grid, sortable grouped tables)."""
import ast
from pathlib import Path

import evaluation

EVALUATION = Path(evaluation.__file__).parent


def _imports_of(module: str) -> set[str]:
    """The evaluation.* modules `module` imports anywhere in its source (function-level imports too)."""
    tree = ast.parse((EVALUATION / f"{module.split('.', 1)[1]}.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {n for n in names if n.startswith("evaluation.") and (EVALUATION / f"{n.split('.', 1)[1]}.py").exists()}


def test_the_report_modules_import_each_other_without_a_cycle():
    path: list[str] = []

    def visit(module: str) -> None:
        assert module not in path, "import cycle: " + " -> ".join(path[path.index(module):] + [module])
        path.append(module)
        for dep in sorted(_imports_of(module)):
            visit(dep)
        path.pop()

    visit("evaluation.report")
    assert "evaluation.report" not in _imports_of("evaluation.report_html")
