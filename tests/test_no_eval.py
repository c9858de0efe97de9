"""No code path may evaluate user text: no eval, exec or compile calls, no sympy parsing."""

from __future__ import annotations

import ast
from pathlib import Path

import piezod

FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__", "sympify", "parse_expr", "lambdify"}


def test_package_never_calls_eval_exec_or_compile() -> None:
    root = Path(piezod.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                func = node.func
                name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
                is_regex = (
                    isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id == "re"
                )
                if name in FORBIDDEN_CALLS and not is_regex:
                    offenders.append(f"{path.relative_to(root)}:{node.lineno} {name}()")
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                if any(n.split(".")[0] == "sympy" for n in names):
                    offenders.append(f"{path.relative_to(root)}:{node.lineno} imports sympy")
    assert not offenders, offenders
