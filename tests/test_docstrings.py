"""Every public function and method of the stages has numpydoc Parameters and Returns.

The stages are kernels, physics, data, learn and shape (issue: a newcomer finds each
equation in one function, with its shapes and units). A function with arguments needs a
``Parameters`` section; one annotated to return something needs ``Returns`` (or
``Yields``). Properties, private names and ``__init__`` (documented on the class) are
exempt.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("kernels", "physics", "data", "learn", "shape")


def _missing(tree: ast.Module, where: str) -> list[str]:
    out: list[str] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for n in getattr(node, "body", []):
            if isinstance(n, ast.ClassDef) and not n.name.startswith("_"):
                visit(n, f"{prefix}{n.name}.")
            elif isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef):
                if n.name.startswith("_") or any(
                    isinstance(d, ast.Name) and d.id == "property" for d in n.decorator_list
                ):
                    continue
                a = n.args
                args = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
                args = [x for x in args if x not in ("self", "cls")]
                args += [x.arg for x in (a.vararg, a.kwarg) if x is not None]
                doc = ast.get_docstring(n) or ""
                returns = n.returns is not None and not (
                    isinstance(n.returns, ast.Constant) and n.returns.value is None
                )
                need = [
                    s
                    for s, needed, present in (
                        ("Parameters", bool(args), "Parameters\n" in doc),
                        ("Returns", returns, "Returns\n" in doc or "Yields\n" in doc),
                    )
                    if needed and not present
                ]
                if need:
                    out.append(f"{where}:{n.lineno} {prefix}{n.name}: no {'/'.join(need)}")

    visit(tree, "")
    return out


def test_public_functions_of_the_stages_have_parameters_and_returns():
    missing = []
    for stage in STAGES:
        for path in sorted((ROOT / "hallnb" / stage).rglob("*.py")):
            where = str(path.relative_to(ROOT))
            missing += _missing(ast.parse(path.read_text()), where)
    assert not missing, f"{len(missing)} without numpydoc sections:\n" + "\n".join(missing)


def test_the_check_finds_a_function_without_sections():
    src = '''
def bare(x: float) -> float:
    """Twice x."""
    return 2 * x

def documented(x: float) -> float:
    """Twice x.

    Parameters
    ----------
    x : float

    Returns
    -------
    float
    """
    return 2 * x

class Thing:
    def method(self) -> int:
        """One."""
        return 1

    @property
    def size(self) -> int:
        return 1
'''
    found = _missing(ast.parse(src), "example.py")
    assert found == [
        "example.py:2 bare: no Parameters/Returns",
        "example.py:20 Thing.method: no Returns",
    ]
