"""A dataclass's type hints as its source writes them, for compiled and pure classes alike.

A class compiled by mypyc keeps its annotations only as runtime classes: ``tuple[float,
float]`` reads back as ``type``, so ``typing.get_type_hints`` cannot tell a pair of floats
from anything else. For a class of a compiled module (its ``__file__`` is not a ``.py``) the
annotations are read from the source the build was made from (``source_path``; the build is
only used while that file is unchanged) and evaluated in the compiled module's namespace, as
``typing.get_type_hints`` evaluates a pure module's postponed annotations.
"""

from __future__ import annotations

import ast
import functools
import sys
import typing
from typing import Any

from rac_native import ROOT, source_path


@functools.cache
def type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints(cls)`` as the pure-Python class gives it, base classes first."""
    hints: dict[str, Any] = {}
    for klass in reversed(cls.__mro__):
        if klass is object:
            continue
        module = sys.modules[klass.__module__]
        if str(getattr(module, "__file__", None) or "").endswith(".py"):
            hints.update(typing.get_type_hints(klass))
        else:
            names = vars(module)
            for name, text in _written(klass.__module__, klass.__qualname__).items():
                hints[name] = eval(text, names)  # what get_type_hints does with a string
    return hints


@functools.cache
def _written(module: str, qualname: str) -> dict[str, str]:
    """Each annotated name of class ``qualname`` in ``module``'s source, with its annotation's
    text (empty for a class the source does not define, e.g. one made at run time)."""
    tree: ast.AST = ast.parse(source_path(module, ROOT).read_text(encoding="utf-8"))
    for part in qualname.split("."):
        found = [n for n in getattr(tree, "body", ()) if isinstance(n, ast.ClassDef)
                 and n.name == part]
        if not found:
            return {}
        tree = found[0]
    out: dict[str, str] = {}
    for node in getattr(tree, "body", ()):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            ann = node.annotation
            text = ann.value if isinstance(ann, ast.Constant) else ast.unparse(ann)
            out[node.target.id] = text
    return out
