"""A safe parser for path expressions in mission files: strings -> casadi expressions.

Only arithmetic (+ - * / **), numbers, the named variables, ``pi`` and ``e``, and a fixed set of
smooth functions are accepted. The string is parsed with :mod:`ast` and walked against an allow
list; nothing is ever evaluated by Python, so attributes, subscripts, lambdas, comprehensions,
imports and keyword arguments cannot reach the interpreter.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Mapping

import casadi as ca

MAX_LENGTH = 400
MAX_NODES = 200
MAX_DEPTH = 30
MAX_EXPONENT = 8.0

_FUNCS: dict[str, tuple[int, Callable[..., ca.SX]]] = {
    "sin": (1, ca.sin),
    "cos": (1, ca.cos),
    "tan": (1, ca.tan),
    "asin": (1, ca.asin),
    "acos": (1, ca.acos),
    "atan": (1, ca.atan),
    "atan2": (2, ca.atan2),
    "sinh": (1, ca.sinh),
    "cosh": (1, ca.cosh),
    "tanh": (1, ca.tanh),
    "exp": (1, ca.exp),
    "log": (1, ca.log),
    "sqrt": (1, ca.sqrt),
}
_CONSTS = {"pi": math.pi, "e": math.e}


class ExpressionError(ValueError):
    """An expression that is not allowed or does not parse; the message says why."""


def parse_expression(text: object, variables: Mapping[str, ca.SX]) -> ca.SX:
    """Parse ``text`` into a casadi expression of ``variables``.

    Only arithmetic, the named variables, numbers, ``pi``/``e`` and a fixed list of functions
    are accepted, with bounds on length and size (no Python evaluation).

    Parameters
    ----------
    text : str or float
        The expression (e.g. ``"2*sin(x)"``) or a number.
    variables : mapping of str to casadi.SX
        Name -> scalar symbol the expression may use.

    Returns
    -------
    casadi.SX, scalar
        The expression.

    Raises
    ------
    ExpressionError
        One line saying what is not allowed or does not parse.
    """
    if isinstance(text, bool) or not isinstance(text, str | int | float):
        kind = type(text).__name__
        raise ExpressionError(f"expected an expression string or a number, got {kind}")
    if isinstance(text, int | float):
        if not math.isfinite(float(text)):
            raise ExpressionError("number is not finite")
        return ca.SX(float(text))
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error in {text!r}: {exc.msg}") from None
    count = sum(1 for _ in ast.walk(tree))
    if count > MAX_NODES:
        raise ExpressionError(f"expression has {count} parts, more than {MAX_NODES}")
    return _Builder(variables).build(tree.body, 0)


class _Builder:
    def __init__(self, variables: Mapping[str, ca.SX]) -> None:
        self.variables = variables

    def build(self, node: ast.AST, depth: int) -> ca.SX:
        if depth > MAX_DEPTH:
            raise ExpressionError(f"expression nested deeper than {MAX_DEPTH}")
        d = depth + 1
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ExpressionError(f"constant {v!r} is not a real number")
            if not math.isfinite(float(v)) or abs(float(v)) > 1e12:
                raise ExpressionError(f"constant {v!r} is out of range")
            return ca.SX(float(v))
        if isinstance(node, ast.Name):
            if node.id in self.variables:
                return self.variables[node.id]
            if node.id in _CONSTS:
                return ca.SX(_CONSTS[node.id])
            allowed = ", ".join(sorted([*self.variables, *_CONSTS]))
            raise ExpressionError(f"unknown name {node.id!r} (allowed: {allowed})")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            val = self.build(node.operand, d)
            return -val if isinstance(node.op, ast.USub) else val
        if isinstance(node, ast.BinOp):
            left = self.build(node.left, d)
            right = self.build(node.right, d)
            op = node.op
            if isinstance(op, ast.Add):
                return left + right
            if isinstance(op, ast.Sub):
                return left - right
            if isinstance(op, ast.Mult):
                return left * right
            if isinstance(op, ast.Div):
                return left / right
            if isinstance(op, ast.Pow):
                if not right.is_constant():
                    raise ExpressionError("exponents must be constant numbers")
                exponent = float(ca.DM(right))
                if abs(exponent) > MAX_EXPONENT:
                    raise ExpressionError(f"exponent {exponent:g} exceeds {MAX_EXPONENT:g}")
                return left**exponent
            raise ExpressionError(f"operator {type(op).__name__} is not allowed")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in _FUNCS:
                names = ", ".join(sorted(_FUNCS))
                raise ExpressionError(f"only these functions may be called: {names}")
            if node.keywords:
                raise ExpressionError("keyword arguments are not allowed")
            arity, fn = _FUNCS[node.func.id]
            if len(node.args) != arity:
                raise ExpressionError(f"{node.func.id}() takes {arity} argument(s)")
            return fn(*(self.build(a, d) for a in node.args))
        raise ExpressionError(f"{type(node).__name__} is not allowed in a path expression")
