"""Safe arithmetic expressions, compiled to jnp-traceable functions.

Uncertainty segments and reference commands in TOML configs are written as
strings such as ``"-0.1*exp(x1*x2)"`` or ``"0.1*abs(q)^alpha"``.  They are parsed
with :mod:`ast` and only a whitelist of nodes is accepted: numbers, the allowed
names, ``+ - * / **``, unary ``+/-`` and calls of the functions in
:data:`FUNCTIONS`.  ``^`` is a power, as in the paper, with the mathematical
precedence (``0.1*abs(x2)^x1`` is ``0.1*(abs(x2)**x1)``).  Nothing is ever passed
to ``eval``.
"""

from __future__ import annotations

import ast
import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

from ._errors import ExpressionError
from ._jax import Array, jnp

__all__ = ["FUNCTIONS", "CompiledExpression", "compile_expression"]

# name -> (attribute of jax.numpy / numpy, number of arguments)
FUNCTIONS: dict[str, tuple[str, int]] = {
    "sin": ("sin", 1),
    "cos": ("cos", 1),
    "tan": ("tan", 1),
    "exp": ("exp", 1),
    "log": ("log", 1),
    "sqrt": ("sqrt", 1),
    "abs": ("abs", 1),
    "tanh": ("tanh", 1),
    "sinh": ("sinh", 1),
    "cosh": ("cosh", 1),
    "arcsin": ("arcsin", 1),
    "arccos": ("arccos", 1),
    "arctan": ("arctan", 1),
    "sign": ("sign", 1),
    "min": ("minimum", 2),
    "max": ("maximum", 2),
}
_BACKENDS = {"jax": jnp, "numpy": np}
CONSTANTS = {"pi": math.pi}

_BINOPS: dict[type, Callable[[Array, Array], Array]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}

Env = dict[str, Array]
Node = Callable[[Env], Array]


class CompiledExpression:
    """A parsed expression; call it with keyword arrays, e.g. ``expr(alpha=a, q=q, t=t)``."""

    def __init__(self, source: str, names: tuple[str, ...], fn: Node, used: frozenset[str]) -> None:
        self.source = source
        self.names = names
        self.used = used
        self._fn = fn

    def __call__(self, **env: Array) -> Array:
        return self._fn(env)

    def __repr__(self) -> str:
        return f"CompiledExpression({self.source!r})"


def _fail(source: str, where: str, message: str, col: int | None) -> ExpressionError:
    pointer = f" at column {col + 1}" if col is not None else ""
    caret = f"\n    {source}\n    {' ' * col}^" if col is not None else f"\n    {source}"
    return ExpressionError(f"{where}: {message}{pointer}{caret}")


@functools.lru_cache(maxsize=4096)
def compile_expression(source: str, names: tuple[str, ...], where: str = "expression",
                       backend: str = "jax") -> CompiledExpression:
    """Parse ``source`` into a jnp (or NumPy) function of the variables ``names``.

    Arguments:
        source: the expression text.
        names: the variable names it may use (e.g. state names, ``x1``.., ``t``).
        where: a label for error messages (e.g. ``"uncertainty segment 3"``).
        backend: ``"jax"`` (default) or ``"numpy"`` (used by the NumPy reference loop).

    Returns:
        A :class:`CompiledExpression`. Results are cached, so the same text gives
        the same function object (and JAX reuses its compiled code).

    Raises:
        ExpressionError: with the position of the problem.
    """
    if not isinstance(source, str):
        raise ExpressionError(f"{where}: expected an expression string, got {type(source).__name__}")
    text = source.strip()
    if not text:
        raise ExpressionError(f"{where}: the expression is empty")
    # '^' is a power as in the paper (x2^2); rewriting it as '**' also gives it the
    # mathematical precedence (0.1*abs(x2)^x1 is 0.1*(abs(x2)**x1)).  col_map maps
    # columns of the rewritten text back to the original for error messages.
    parsed, col_map = [], []
    for i, ch in enumerate(text):
        parsed.append("**" if ch == "^" else ch)
        col_map.extend([i, i] if ch == "^" else [i])
    col_map.append(len(text))
    parsed_text = "".join(parsed)

    def orig(col: int | None) -> int | None:
        return None if col is None else col_map[min(max(col, 0), len(col_map) - 1)]

    try:
        tree = ast.parse(parsed_text, mode="eval")
    except SyntaxError as exc:
        col = (exc.offset - 1) if exc.offset else None
        raise _fail(text, where, f"invalid syntax ({exc.msg})", orig(col)) from None
    allowed = set(names)
    used: set[str] = set()
    xp = _BACKENDS[backend]

    def build(node: ast.AST) -> Node:
        col = orig(getattr(node, "col_offset", None))
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise _fail(text, where, f"only numbers are allowed as constants, got {node.value!r}", col)
            value = float(node.value)
            return lambda env: value
        if isinstance(node, ast.Name):
            name = node.id
            if name in allowed:
                used.add(name)
                return lambda env: env[name]
            if name in CONSTANTS:
                const = CONSTANTS[name]
                return lambda env: const
            if name in FUNCTIONS:
                raise _fail(text, where, f"function {name!r} must be called, e.g. {name}(x)", col)
            raise _fail(
                text, where,
                f"unknown name {name!r}; allowed names: {', '.join(sorted(allowed | set(CONSTANTS)))}", col,
            )
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise _fail(text, where, f"operator {type(node.op).__name__} is not allowed; use + - * / ** or ^", col)
            left, right = build(node.left), build(node.right)
            return lambda env: op(left(env), right(env))
        if isinstance(node, ast.UnaryOp):
            operand = build(node.operand)
            if isinstance(node.op, ast.USub):
                return lambda env: -operand(env)
            if isinstance(node.op, ast.UAdd):
                return operand
            raise _fail(text, where, f"unary operator {type(node.op).__name__} is not allowed", col)
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise _fail(text, where, "only calls of plain function names are allowed", col)
            fname = node.func.id
            if fname not in FUNCTIONS:
                raise _fail(
                    text, where,
                    f"unknown function {fname!r}; allowed functions: {', '.join(sorted(FUNCTIONS))}", col,
                )
            attr, arity = FUNCTIONS[fname]
            fn = getattr(xp, attr)
            if node.keywords or len(node.args) != arity:
                raise _fail(text, where, f"{fname}() takes {arity} positional argument(s)", col)
            args = [build(a) for a in node.args]
            if arity == 1:
                (a0,) = args
                return lambda env: fn(a0(env))
            return lambda env: fn(*(a(env) for a in args))
        raise _fail(
            text, where,
            f"unsupported syntax ({type(node).__name__}); only numbers, names, + - * / ** ^ and "
            "function calls are allowed",
            col,
        )

    fn = build(tree)
    return CompiledExpression(text, tuple(names), fn, frozenset(used))


def expression_names(state_names: Sequence[str]) -> tuple[str, ...]:
    """The variables an uncertainty expression may use: state names, x1..x_np, and t."""
    aliases = tuple(f"x{i + 1}" for i in range(len(state_names)))
    return tuple(dict.fromkeys((*state_names, *aliases, "t")))
