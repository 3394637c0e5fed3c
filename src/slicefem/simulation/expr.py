"""A small, safe expression language for selections in scene files.

Arithmetic (``+ - * / ** %``), comparisons (chains allowed), ``and / or / not``,
parentheses, numbers, the names given by the caller (``x, y, z, r`` and mesh bounds such
as ``zmin``), the constants ``pi`` and ``e``, and the functions ``abs, sqrt, sin, cos, tan,
exp, log, min, max, hypot``. The text is parsed with :mod:`ast` and every node is checked
against this whitelist before it is turned into a numpy closure: nothing is ever executed
(no attribute access, subscripts, lambdas, comprehensions, strings or other calls).
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from slicefem._errors import InputError

__all__ = ["Expression", "parse_expression"]

_BIN = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow, ast.Mod: operator.mod}
_CMP = {ast.Lt: np.less, ast.LtE: np.less_equal, ast.Gt: np.greater,
        ast.GtE: np.greater_equal, ast.Eq: np.equal, ast.NotEq: np.not_equal}
_FUNCS: dict[str, Callable[..., Any]] = {
    "abs": np.abs, "sqrt": np.sqrt, "sin": np.sin, "cos": np.cos, "tan": np.tan,
    "exp": np.exp, "log": np.log, "min": np.minimum, "max": np.maximum, "hypot": np.hypot,
}
_CONST = {"pi": float(np.pi), "e": float(np.e)}

Env = Mapping[str, Any]


class Expression:
    """A parsed expression; call it with a mapping of variable values (numpy arrays)."""

    def __init__(self, text: str, fn: Callable[[Env], Any], names: frozenset[str]) -> None:
        self.text = text
        self._fn = fn
        self.names = names

    def __call__(self, env: Env) -> Any:
        return self._fn(env)

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"


def parse_expression(text: str, variables: Iterable[str] = ("x", "y", "z", "r")) -> Expression:
    """Parse ``text`` into an :class:`Expression` over ``variables``.

    Raises
    ------
    InputError
        For a syntax error or anything outside the whitelist; the message quotes it.

    Examples
    --------
    >>> import numpy as np
    >>> f = parse_expression("x < 0.5 and not (r > 2 or z == 1)")
    >>> f({"x": np.array([0.1, 0.9]), "y": 0.0, "z": 0.0, "r": np.array([1.0, 1.0])})
    array([ True, False])
    >>> parse_expression("__import__('os')")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    slicefem._errors.InputError: expression "__import__('os')": function calls other than ...
    """
    if not isinstance(text, str):
        raise InputError(f"expression must be a string; got {text!r}")
    if len(text) > 2000:
        raise InputError("expression is longer than 2000 characters")
    allowed = frozenset(variables)
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as err:
        raise InputError(f"expression {text!r}: syntax error at column {err.offset}") from None
    used: set[str] = set()

    def fail(msg: str) -> InputError:
        return InputError(f"expression {text!r}: {msg}")

    def build(node: ast.AST) -> Callable[[Env], Any]:  # noqa: C901
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise fail(f"only numbers are allowed as constants; got {node.value!r}")
            v = float(node.value)
            return lambda env: v
        if isinstance(node, ast.Name):
            name = node.id
            if name in allowed:
                used.add(name)
                return lambda env: env[name]
            if name in _CONST:
                c = _CONST[name]
                return lambda env: c
            raise fail(f"unknown name {name!r}; allowed: {', '.join(sorted(allowed))}, pi, e")
        if isinstance(node, ast.BinOp):
            op = _BIN.get(type(node.op))
            if op is None:
                raise fail(f"operator {type(node.op).__name__} is not allowed")
            a, b = build(node.left), build(node.right)
            return lambda env: op(a(env), b(env))
        if isinstance(node, ast.UnaryOp):
            v = build(node.operand)
            if isinstance(node.op, ast.USub):
                return lambda env: -v(env)
            if isinstance(node.op, ast.UAdd):
                return v
            if isinstance(node.op, ast.Not):
                return lambda env: np.logical_not(v(env))
            raise fail(f"operator {type(node.op).__name__} is not allowed")
        if isinstance(node, ast.BoolOp):
            parts = [build(v) for v in node.values]
            comb = np.logical_and if isinstance(node.op, ast.And) else np.logical_or

            def boolop(env: Env) -> Any:
                out = parts[0](env)
                for p in parts[1:]:
                    out = comb(out, p(env))
                return out
            return boolop
        if isinstance(node, ast.Compare):
            ops = []
            for o in node.ops:
                f = _CMP.get(type(o))
                if f is None:
                    raise fail(f"comparison {type(o).__name__} is not allowed")
                ops.append(f)
            terms = [build(node.left)] + [build(c) for c in node.comparators]

            def compare(env: Env) -> Any:
                vals = [t(env) for t in terms]
                out = ops[0](vals[0], vals[1])
                for k in range(1, len(ops)):
                    out = np.logical_and(out, ops[k](vals[k], vals[k + 1]))
                return out
            return compare
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in _FUNCS or node.keywords:
                raise fail(f"function calls other than {', '.join(_FUNCS)} are not allowed")
            fn = _FUNCS[node.func.id]
            args = [build(a) for a in node.args]
            if not 1 <= len(args) <= 2:
                raise fail(f"{node.func.id} takes 1 or 2 arguments")
            return lambda env: fn(*[a(env) for a in args])
        if isinstance(node, ast.IfExp):
            c, a, b = build(node.test), build(node.body), build(node.orelse)
            return lambda env: np.where(c(env), a(env), b(env))
        raise fail(f"{type(node).__name__} is not allowed")

    fn = build(tree)
    return Expression(text, fn, frozenset(used))


def point_env(points: np.ndarray, extra: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Variables ``x, y, z, r`` (``r`` = distance from the z axis) of ``(n, 3)`` points."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    env: dict[str, Any] = {"x": x, "y": y, "z": z, "r": np.hypot(x, y)}
    env.update(extra or {})
    return env
