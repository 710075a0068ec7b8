"""Issue 37 item 12: figure code sits below what draws it. `service/sweep/report.py` and `figures.py` imported each
other, and `service/sweep/` imported `service/cli/plots.py` from above it."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at the top or inside a function, `TYPE_CHECKING` blocks included."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found |= {f"{node.module}.{alias.name}" for alias in node.names}
    return found


def _under(modules: set[str], package: str) -> set[str]:
    return {m for m in modules if m == package or m.startswith(package + ".")}


def test_the_sweep_figures_do_not_import_the_report():
    assert not _under(_imports(ROOT / "service/sweep/figures.py"), "service.sweep.report")
    assert not _under(_imports(ROOT / "service/sweep/results.py"), "service.sweep.report")
    assert not _under(_imports(ROOT / "service/sweep/results.py"), "service.sweep.figures")


def test_figure_code_imports_neither_the_cli_nor_the_sweeps():
    for path in sorted((ROOT / "service/figures").glob("*.py")):
        imports = _imports(path)
        assert not _under(imports, "service.cli") and not _under(imports, "service.sweep"), path.name


def test_nothing_in_the_sweeps_imports_the_cli():
    for path in sorted((ROOT / "service/sweep").glob("*.py")):
        imports = _imports(path)
        assert not _under(imports, "service.cli"), f"{path.name}: {sorted(_under(imports, 'service.cli'))}"
