"""The package's architecture, checked: imports only point down the layers (the import-linter
contract in pyproject.toml), no function is longer than the house limit, and nothing cites a
specification file users of the repository do not have."""

import ast
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ghz_jax"
MAX_FUNCTION_LINES = 80  # a function's body, its docstring excluded


@pytest.mark.skipif(shutil.which("lint-imports") is None, reason="import-linter not installed")
def test_layers_import_only_downward():
    proc = subprocess.run(["lint-imports", "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]


def _function_lengths():
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body
                if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                    body = body[1:] or body  # the docstring does not count
                yield f"{path.relative_to(ROOT)}:{node.lineno} {node.name}", body[-1].end_lineno - body[0].lineno + 1


def test_no_function_longer_than_the_limit():
    long = {name: n for name, n in _function_lengths() if n > MAX_FUNCTION_LINES}
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_no_citation_of_a_file_outside_the_repository():
    cited = [str(p.relative_to(ROOT)) for folder in ("ghz_jax", "notebooks", "experiments")
             for p in (ROOT / folder).rglob("*") if p.is_file() and p.suffix in (".py", ".ipynb", ".csv")
             and "MODEL.md" in p.read_text(errors="ignore")]
    assert not cited, cited
