"""One definition of a numeric function, two forms: over arrays, and over plain floats.

A *batched* function is written once over an array namespace `xp` (numpy, or anything with
its functions): every decision is an `xp.where(cond, a, b)`, a mask is combined with `&`,
`|` and `~`, and a branch that only some elements need is guarded by `if xp.any(mask):`.
Called with `xp = numpy` and arrays, it computes every element at once (the `fast` study
executor, over points and robots).

`scalar_forms` compiles the same source a second time for one element in plain floats, as a
robot calls it every tick: `xp.where(c, a, b)` becomes `(a if c else b)` (so only the branch
taken is computed), `xp.any(m)` becomes `m`, and `&`, `|`, `~` become `and`, `or`, `not`.
Nothing else changes: the same operations on the same values in the same order, so the two
forms agree to the last bit wherever the namespace's functions do (`SCALAR`: the `math`
module's). The scalar form keeps the source's file and line numbers for tracebacks.
"""

from __future__ import annotations
import __future__

import ast
import inspect
import math
import textwrap
from collections.abc import Callable
from typing import Any


class SCALAR:
    """The namespace `xp` of the scalar forms: numpy's names for the `math` module's functions.

    No `where` and no `any`: the scalar forms have none (a call left over would fail loudly).
    """

    arctan2 = math.atan2
    hypot = math.hypot
    cos = math.cos
    sin = math.sin
    maximum = max


class _ToScalar(ast.NodeTransformer):
    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        f = node.func
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "xp":
            if f.attr == "where":
                if len(node.args) != 3 or node.keywords:
                    raise SyntaxError(f"line {node.lineno}: xp.where takes (cond, a, b)")
                cond, a, b = node.args
                return ast.copy_location(ast.IfExp(test=cond, body=a, orelse=b), node)
            if f.attr == "any":
                if len(node.args) != 1 or node.keywords:
                    raise SyntaxError(f"line {node.lineno}: xp.any takes (mask)")
                return node.args[0]
        return node

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.op, ast.BitAnd):
            return ast.copy_location(ast.BoolOp(op=ast.And(), values=[node.left, node.right]), node)
        if isinstance(node.op, ast.BitOr):
            return ast.copy_location(ast.BoolOp(op=ast.Or(), values=[node.left, node.right]), node)
        return node

    def visit_UnaryOp(self, node: ast.UnaryOp) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.op, ast.Invert):
            return ast.copy_location(ast.UnaryOp(op=ast.Not(), operand=node.operand), node)
        return node


def scalar_forms(namespace: dict[str, Any], functions: list[Callable[..., Any]]) -> dict[str, Callable[..., Any]]:
    """The scalar forms of batched `functions` (defined in the module whose globals are `namespace`).

    Each form runs in a copy of `namespace` in which the batched functions' names are their
    scalar forms, so a batched function calling another calls its scalar form. Returns them by name.
    """
    scope = dict(namespace)
    out: dict[str, Callable[..., Any]] = {}
    for fn in functions:
        lines, first = inspect.getsourcelines(fn)
        tree = ast.parse(textwrap.dedent("".join(lines)))
        (node,) = tree.body
        if not isinstance(node, ast.FunctionDef):
            raise TypeError(f"{fn.__name__}: not a function definition")
        node.decorator_list = []
        tree = ast.fix_missing_locations(_ToScalar().visit(tree))
        ast.increment_lineno(tree, first - 1)
        code = compile(tree, inspect.getsourcefile(fn) or "<batched>", "exec",
                       flags=__future__.annotations.compiler_flag, dont_inherit=True)
        exec(code, scope)  # noqa: S102
        out[fn.__name__] = scope[fn.__name__]
    return out
