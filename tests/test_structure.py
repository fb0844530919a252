"""The tree's size limits (issue 14): no source file over 800 lines and no function over 80 lines,
in the packages, the benchmarks and the tests (the CDR codec's generated code is built at run time,
never a file here)."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_FILE_LINES = 800
MAX_FUNCTION_LINES = 80


def _sources() -> list:
    roots = [REPO / "ros_ws" / "src", REPO / "bench", REPO / "tests"]
    skip = {"build", "install", "log", "__pycache__"}
    return sorted(p for root in roots for p in root.rglob("*.py") if not skip & set(p.relative_to(REPO).parts))


def _long_functions(tree: ast.AST) -> list:
    return [(n.name, n.lineno, n.end_lineno - n.lineno + 1) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES]


def test_the_check_finds_what_it_looks_for():
    """The counters themselves: a 90-line function is found, an 80-line one is not."""
    body = "\n".join(f"    x{i} = {i}" for i in range(88))
    long_fn = ast.parse(f"def f():\n{body}\n    return 0\n")
    assert _long_functions(long_fn) == [("f", 1, 90)]
    ok = ast.parse("def g():\n" + "\n".join(f"    y{i} = {i}" for i in range(78)) + "\n    return 0\n")
    assert _long_functions(ok) == []
    assert len(_sources()) > 100


def test_no_source_file_over_800_lines():
    big = {str(p.relative_to(REPO)): n for p in _sources() if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES}
    assert big == {}, f"files over {MAX_FILE_LINES} lines: {big}"


def test_no_function_over_80_lines():
    found = {}
    for p in _sources():
        for name, line, n in _long_functions(ast.parse(p.read_text(), str(p))):
            found[f"{p.relative_to(REPO)}:{line} {name}"] = n
    assert found == {}, f"functions over {MAX_FUNCTION_LINES} lines: {found}"
