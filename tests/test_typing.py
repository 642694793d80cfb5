"""Every public function of the package annotates its parameters (issue #19).

"Public": a module-level function, or a method of a public class, whose name does not start
with ``_`` (``__init__`` and ``__call__`` count), in a module whose name does not start with
``_`` (``__init__.py`` counts). Every parameter but ``self`` and ``cls`` needs a hint; array
shapes go in the docstring (``float[S, A]``). Read from the source (no import), so the check
is cheap and sees every module.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "npbrs"
EXEMPT = ("__init__", "__call__")


def _missing_in(body: list[ast.stmt], public: bool, prefix: str) -> list[tuple[int, str]]:
    out = []
    for node in body:
        if isinstance(node, ast.ClassDef):
            out += _missing_in(
                node.body, public and not node.name.startswith("_"), prefix + node.name + "."
            )
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            if not public or (node.name.startswith("_") and node.name not in EXEMPT):
                continue
            a = node.args
            params = a.posonlyargs + a.args + a.kwonlyargs + [x for x in (a.vararg, a.kwarg) if x]
            missing = [
                p.arg for p in params if p.annotation is None and p.arg not in ("self", "cls")
            ]
            if missing:
                out.append((node.lineno, f"{prefix}{node.name}({', '.join(missing)})"))
    return out


def unannotated() -> list[str]:
    """``path:line Class.function(params)`` of every public function with a bare parameter."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        public = not path.name.startswith("_") or path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"))
        where = path.relative_to(PACKAGE.parent)
        out += [f"{where}:{line} {name}" for line, name in _missing_in(tree.body, public, "")]
    return out


def test_the_check_finds_bare_parameters():
    source = (
        "def f(a, b: int, *args, c=1, **kw): ...\n"
        "def _g(x): ...\n"
        "class C:\n    def __init__(self, y): ...\n    def _h(self, z): ...\n"
        "class _D:\n    def m(self, w): ...\n"
    )
    found = [name for _, name in _missing_in(ast.parse(source).body, True, "")]
    assert found == ["f(a, c, args, kw)", "C.__init__(y)"]


def test_every_public_function_annotates_its_parameters():
    missing = unannotated()
    if missing:
        pytest.fail(
            f"{len(missing)} public functions have parameters without a type hint:\n"
            + "\n".join(missing),
            pytrace=False,
        )
