"""Safe arithmetic expressions, compiled to jnp-traceable functions.

Uncertainty segments and reference commands in TOML configs are written as
strings such as ``"-0.1*exp(x1*x2)"`` or ``"0.1*abs(q)^alpha"``.  They are parsed
with :mod:`ast` and only a whitelist of nodes is accepted: numbers, the allowed
names, ``+ - * / **``, unary ``+/-`` and calls of the functions in
:data:`FUNCTIONS`.  ``^`` is a power, as in the paper, with the mathematical
precedence (``0.1*abs(x2)^x1`` is ``0.1*(abs(x2)**x1)``).  Nothing is ever passed
to ``eval``.

Hostile input is refused with an :class:`~lstmac.ExpressionError` that names the
problem and its column, quickly:

* the text is at most :data:`MAX_LENGTH` characters, printable, and nested at most
  :data:`MAX_DEPTH` levels deep (parentheses, operators, calls; a chain of ``+ -``
  or of ``* /`` counts as one level, so a sum of thousands of terms is fine: it is
  evaluated left to right in a loop, not by recursion);
* every constant sub-expression (``1/0``, ``10^10^10``, ``(-1)^0.5``, ``log(0)``) is
  evaluated once while compiling, in float64 without big integers, and must be a
  finite real number; a division by a constant zero is refused too.
"""

from __future__ import annotations

import ast
import functools
import io
import math
import tokenize
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lstmac._errors import ExpressionError
from lstmac._jax import Array, jnp

__all__ = ["FUNCTIONS", "MAX_DEPTH", "MAX_LENGTH", "CompiledExpression", "compile_expression"]

#: the longest expression text accepted (characters).
MAX_LENGTH = 10_000
#: the deepest nesting accepted: parentheses, and operators / calls in the parsed tree.
MAX_DEPTH = 100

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
_SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "^"}
# left-associative chains of one precedence level: evaluated in a loop (no recursion)
_CHAINS = ({ast.Add, ast.Sub}, {ast.Mult, ast.Div})
# terms parsed at once when a chain is too long for ast in one piece
_BLOCK = 64
# whitespace that may appear in a config string (TOML multi-line strings)
_SPACES = {"\t": " ", "\n": " ", "\r": " ", "\f": " ", "\v": " "}

Env = dict[str, Array]
Node = Callable[[Env], Array]


class CompiledExpression:
    """A parsed expression; call it with keyword arrays, e.g. ``expr(alpha=a, q=q, t=t)``."""

    def __init__(
        self,
        source: str,
        names: tuple[str, ...],
        fn: Node,
        used: frozenset[str],
        backend: str = "jax",
        where: str = "expression",
    ) -> None:
        self.source = source
        self.names = names
        self.used = used
        self._fn = fn
        self._backend = backend
        self._where = where

    def __call__(self, **env: Array) -> Array:
        missing = sorted(self.used.difference(env))
        if missing:
            raise ExpressionError(
                f"{self._where}: no value given for {', '.join(map(repr, missing))} in {self.source!r}"
            )
        # plain Python numbers become float64 arrays, so that (-0.5)**0.5 is nan, never complex
        xp = _BACKENDS[self._backend]
        values = {
            k: (xp.asarray(v, dtype=xp.float64) if isinstance(v, (bool, int, float)) else v) for k, v in env.items()
        }
        return self._fn(values)

    def __repr__(self) -> str:
        return f"CompiledExpression({self.source!r})"


def _window(source: str, col: int | None, width: int = 72) -> tuple[str, int | None]:
    """A piece of ``source`` of at most ``width`` characters around ``col`` (long inputs)."""
    if len(source) <= width:
        return source, col
    half = width // 2
    centre = 0 if col is None else col
    lo = max(0, min(centre - half, len(source) - width))
    hi = lo + width
    piece = ("..." if lo > 0 else "") + source[lo:hi] + ("..." if hi < len(source) else "")
    return piece, None if col is None else col - lo + (3 if lo > 0 else 0)


def _fail(source: str, where: str, message: str, col: int | None) -> ExpressionError:
    pointer = f" at column {col + 1}" if col is not None else ""
    shown, caret_col = _window(source, col)
    caret = f"\n    {shown}\n    {' ' * caret_col}^" if caret_col is not None else f"\n    {shown}"
    return ExpressionError(f"{where}: {message}{pointer}{caret}")


def _short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Parsed:
    """The text after ``^`` -> ``**``, with the map of its columns back to the original."""

    def __init__(self, text: str) -> None:
        parsed, col_map = [], []
        for i, ch in enumerate(text):
            parsed.append("**" if ch == "^" else ch)
            col_map.extend([i, i] if ch == "^" else [i])
        col_map.append(len(text))
        self.text = "".join(parsed)
        self.col_map = col_map

    def orig(self, col: int | None) -> int | None:
        return None if col is None else self.col_map[min(max(col, 0), len(self.col_map) - 1)]


def _prescan(text: str, where: str) -> None:
    """Refuse unprintable characters and parentheses nested deeper than MAX_DEPTH (cheap, before ast)."""
    depth = 0
    opened: list[int] = []
    for i, ch in enumerate(text):
        if not ch.isprintable():
            raise _fail(
                _short(text.encode("unicode_escape").decode("ascii"), 72),
                where,
                f"unprintable character {ch!r} at column {i + 1} (only numbers, names, "
                "operators and parentheses are allowed)",
                None,
            )
        if ch in "([{":
            depth += 1
            opened.append(i)
            if depth > MAX_DEPTH:
                raise _fail(text, where, f"parentheses are nested more than {MAX_DEPTH} levels deep", i)
        elif ch in ")]}":
            if depth == 0:
                raise _fail(text, where, f"unmatched {ch!r}", i)
            depth -= 1
            opened.pop()
    if opened:
        raise _fail(text, where, f"{text[opened[-1]]!r} is never closed", opened[-1])


def _to_char_columns(tree: ast.AST, source: str) -> None:
    """ast columns are UTF-8 byte offsets: turn them into character offsets (non-ASCII text)."""
    if source.isascii():
        return
    byte_to_char: dict[int, int] = {}
    pos = 0
    for i, ch in enumerate(source):
        byte_to_char[pos] = i
        pos += len(ch.encode("utf-8"))
    byte_to_char[pos] = len(source)
    for node in ast.walk(tree):
        for attr in ("col_offset", "end_col_offset"):
            value = getattr(node, attr, None)
            if value is not None:
                setattr(node, attr, byte_to_char.get(value, min(value, len(source))))


class _TooDeep(Exception):
    """ast could not build the tree (its recursion or stack limit)."""


def _ast_parse(source: str) -> ast.expr:
    try:
        with warnings.catch_warnings():  # e.g. "invalid decimal literal" for 1if: an error follows anyway
            warnings.simplefilter("ignore", SyntaxWarning)
            tree = ast.parse(source, mode="eval")
    except (RecursionError, MemoryError):
        raise _TooDeep from None
    _to_char_columns(tree, source)
    return tree.body


def _split_top_level(text: str, lo: int, hi: int, ops: dict[str, type]) -> list[tuple[type | None, int, int]] | None:
    """Split ``text[lo:hi]`` at its top-level binary operators ``ops`` (tokenize, no recursion).

    Returns ``[(op, start, end), ...]`` (the first op is None), or None when the span has no
    such operator.

    Raises:
        SyntaxError: when the span cannot be tokenised.
    """
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(text[lo:hi]).readline))
    except (tokenize.TokenError, SyntaxError) as exc:
        raise SyntaxError(f"the text cannot be tokenised: {exc.args[0] if exc.args else exc}") from None
    parts: list[tuple[type | None, int, int]] = []
    depth, start, op = 0, lo, None
    prev: tokenize.TokenInfo | None = None
    for tok in tokens:
        if tok.type in (tokenize.NEWLINE, tokenize.NL, tokenize.ENDMARKER, tokenize.COMMENT):
            continue
        if tok.string in "([{" and tok.type == tokenize.OP:
            depth += 1
        elif tok.string in ")]}" and tok.type == tokenize.OP:
            depth -= 1
        elif depth == 0 and tok.type == tokenize.OP and tok.string in ops and prev is not None:
            binary = prev.type in (tokenize.NAME, tokenize.NUMBER, tokenize.STRING) or prev.string in ")]}"
            if binary:
                col = lo + tok.start[1]
                parts.append((op, start, col))
                op, start = ops[tok.string], lo + tok.end[1]
        prev = tok
    if not parts:
        return None
    parts.append((op, start, hi))
    return parts


@functools.lru_cache(maxsize=4096)
def compile_expression(
    source: str, names: tuple[str, ...], where: str = "expression", backend: str = "jax"
) -> CompiledExpression:
    """Parse ``source`` into a jnp (or NumPy) function of the variables ``names``.

    Arguments:
        source: the expression text (at most :data:`MAX_LENGTH` characters).
        names: the variable names it may use (e.g. state names, ``x1``.., ``t``).
        where: a label for error messages (e.g. ``"uncertainty segment 3"``).
        backend: ``"jax"`` (default) or ``"numpy"`` (used by the NumPy reference loop).

    Returns:
        A :class:`CompiledExpression`. Results are cached, so the same text gives
        the same function object (and JAX reuses its compiled code).

    Raises:
        ExpressionError: with the position of the problem: bad syntax, a name or
            function that is not allowed, input too long or nested too deeply, a
            constant sub-expression that is not a finite real number.
    """
    if not isinstance(source, str):
        raise ExpressionError(f"{where}: expected an expression string, got {type(source).__name__}")
    if backend not in _BACKENDS:
        raise ExpressionError(f"{where}: unknown backend {backend!r}; use 'jax' or 'numpy'")
    if len(source) > 4 * MAX_LENGTH:
        raise ExpressionError(f"{where}: the expression is {len(source)} characters long; the limit is {MAX_LENGTH}")
    text = "".join(_SPACES.get(ch, ch) for ch in source).strip()
    if not text:
        raise ExpressionError(f"{where}: the expression is empty")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"{where}: the expression is {len(text)} characters long; the limit is {MAX_LENGTH}")
    _prescan(text, where)
    # '^' is a power as in the paper (x2^2); rewriting it as '**' also gives it the
    # mathematical precedence (0.1*abs(x2)^x1 is 0.1*(abs(x2)**x1)).
    P = _Parsed(text)
    orig = P.orig
    too_deep = (
        f"the expression is nested too deeply to parse (more than {MAX_DEPTH} levels: "
        "a long power tower or a long run of signs?)"
    )

    def parse_span(lo: int, hi: int) -> ast.expr:
        """The tree of ``P.text[lo:hi]``, columns relative to the whole text."""
        piece = P.text[lo:hi]
        if lo > 0:  # keep the columns: the span sits at its own place, inside parentheses
            piece = "(" + " " * (lo - 1) + piece + ")"
        return _ast_parse(piece)

    def syntax_error(exc: SyntaxError) -> ExpressionError:
        col = (exc.offset - 1) if exc.offset else None
        if col is not None and exc.text is not None and not exc.text.isascii():
            col = len(exc.text.encode("utf-8")[:col].decode("utf-8", "ignore"))
        return _fail(text, where, f"invalid syntax ({exc.msg})", orig(col))

    try:
        tree: ast.expr | tuple = _ast_parse(P.text)
    except SyntaxError as exc:
        raise syntax_error(exc) from None
    except _TooDeep:
        # A very long sum or product exceeds ast's own recursion limit: split it at its
        # top-level operators and parse the terms one by one (the chain is a loop anyway).
        tree = ("chain", 0, len(P.text))

    allowed = set(names)
    used: set[str] = set()
    xp = _BACKENDS[backend]

    def snippet(node: Any) -> str:
        lo = orig(getattr(node, "col_offset", None))
        hi = orig(getattr(node, "end_col_offset", None))
        if lo is None or hi is None or hi <= lo:
            return ""
        return _short(text[lo:hi])

    def bad_constant(node: Any, problem: str) -> ExpressionError:
        frag = snippet(node)
        return _fail(
            text, where, f"{problem} in {frag!r}" if frag else problem, orig(getattr(node, "col_offset", None))
        )

    def finite(value: Any, node: Any, call: bool = False) -> float:
        if isinstance(value, complex):
            raise bad_constant(
                node, f"the constant sub-expression has a complex value ({value:.6g}); only real values are allowed"
            )
        value = float(value)
        if math.isnan(value):
            raise bad_constant(
                node,
                "the constant sub-expression is not a real number (nan: an argument outside the function's domain?)",
            )
        if math.isinf(value):
            reason = "not a finite float64: an overflow, or a pole such as log(0)" if call else "it overflows float64"
            raise bad_constant(node, f"the constant sub-expression is {value} ({reason})")
        return value

    def fold_binop(op: type, a: float, b: float, node: Any) -> float:
        if op is ast.Div and b == 0.0:
            raise bad_constant(node, "division by zero")
        if op is ast.Pow:
            if a == 0.0 and b < 0.0:
                raise bad_constant(node, "0 raised to a negative power")
            if a < 0.0 and b != math.floor(b):
                raise bad_constant(
                    node,
                    f"a negative number ({a:g}) to a non-integer power ({b:g}) "
                    "is complex; only real values are allowed",
                )
        try:
            value = _BINOPS[op](a, b)
        except OverflowError:
            raise bad_constant(node, "the constant sub-expression overflows float64 (|value| > 1.8e308)") from None
        except ZeroDivisionError:  # pragma: no cover - caught above
            raise bad_constant(node, "division by zero") from None
        return finite(value, node)

    def build_chain(first: Any, rest: list[tuple[type, Any, Any]], depth: int) -> tuple[Node, float | None]:
        """``first op1 t1 op2 t2 ...`` left to right; ``rest`` holds (op, operand, node of the prefix)."""
        f0, c0 = build(first, depth + 1)
        steps: list[tuple[Callable[[Array, Array], Array], Node]] = []
        acc = c0
        for op, operand, prefix in rest:
            f, c = build(operand, depth + 1)
            if op is ast.Div and c == 0.0:
                raise bad_constant(prefix, "division by zero")
            if acc is not None and c is not None and not steps:
                acc = fold_binop(op, acc, c, prefix)
                continue
            if acc is not None and not steps:
                f0, acc = (lambda value: lambda env: value)(acc), None
            steps.append((_BINOPS[op], f))
        if not steps:
            value = acc
            return (lambda env: value), value
        head, chain = f0, tuple(steps)

        def run(env: Env) -> Array:
            out = head(env)
            for op_fn, fn in chain:
                out = op_fn(out, fn(env))
            return out

        return run, None

    def spine(node: ast.BinOp, group: set[type]) -> tuple[Any, list[tuple[type, Any, Any]]]:
        """Flatten a left-associative chain ``((a op b) op c) ...`` without recursion."""
        rest = []
        cur: Any = node
        while isinstance(cur, ast.BinOp) and type(cur.op) in group:
            rest.append((type(cur.op), cur.right, cur))
            cur = cur.left
        rest.reverse()
        return cur, rest

    def split_chain(lo: int, hi: int, depth: int) -> tuple[Node, float | None]:
        """A span ast cannot parse in one piece: a chain of terms split at + - (or * /), parsed
        in blocks of _BLOCK terms (a block whose terms are still too deep: term by term)."""
        for ops, _group in (
            ({"+": ast.Add, "-": ast.Sub}, {ast.Add, ast.Sub}),
            ({"*": ast.Mult, "/": ast.Div}, {ast.Mult, ast.Div}),
        ):
            try:
                parts = _split_top_level(P.text, lo, hi, ops)
            except SyntaxError as exc:
                raise _fail(text, where, f"invalid syntax ({exc.msg})", None) from None
            if parts is None:
                continue
            terms: list[tuple[type | None, Any, int]] = []  # (op, node or ("chain", a, b), end column)
            for k in range(0, len(parts), _BLOCK):
                block = parts[k : k + _BLOCK]
                try:
                    tree: Any = parse_span(block[0][1], block[-1][2])
                    # the block's top len(block) - 1 spine nodes are exactly its top-level operators
                    rest = []
                    for _ in range(len(block) - 1):
                        rest.append((type(tree.op), tree.right, tree.right.end_col_offset))
                        tree = tree.left
                    rest.reverse()
                    terms.append((block[0][0], tree, tree.end_col_offset))
                    terms.extend(rest)
                except SyntaxError as exc:
                    raise syntax_error(exc) from None
                except _TooDeep:
                    for op, a, b in block:
                        try:
                            terms.append((op, parse_span(a, b), b))
                        except SyntaxError as exc:
                            raise syntax_error(exc) from None
                        except _TooDeep:
                            terms.append((op, ("chain", a, b), b))
            first = terms[0][1]
            return build_chain(first, [(op, term, _Span(lo, end)) for op, term, end in terms[1:]], depth)
        raise _fail(text, where, too_deep, orig(lo))

    def build(node: Any, depth: int) -> tuple[Node, float | None]:
        """The function of one node, and its value when it is constant."""
        if isinstance(node, tuple):  # ("chain", lo, hi): a span too long for ast in one piece
            return split_chain(node[1], node[2], depth)
        col = orig(getattr(node, "col_offset", None))
        if depth > MAX_DEPTH:
            raise _fail(
                text,
                where,
                f"the expression is nested more than {MAX_DEPTH} levels deep (operators, calls and parentheses)",
                col,
            )
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise _fail(text, where, f"only numbers are allowed as constants, got {_short(repr(node.value))}", col)
            try:
                value = float(node.value)
            except OverflowError:
                raise bad_constant(node, "the number is too large for float64 (|value| > 1.8e308)") from None
            if not math.isfinite(value):
                raise bad_constant(node, "the number is too large for float64 (|value| > 1.8e308)")
            return (lambda env: value), value
        if isinstance(node, ast.Name):
            name = node.id
            if name in allowed:
                used.add(name)
                return (lambda env: env[name]), None
            if name in CONSTANTS:
                const = CONSTANTS[name]
                return (lambda env: const), const
            if name in FUNCTIONS:
                raise _fail(text, where, f"function {name!r} must be called, e.g. {name}(x)", col)
            raise _fail(
                text,
                where,
                f"unknown name {_short(name)!r}; allowed names: {', '.join(sorted(allowed | set(CONSTANTS)))}",
                col,
            )
        if isinstance(node, ast.BinOp):
            op_type = type(node.op)
            if op_type not in _BINOPS:
                raise _fail(text, where, f"operator {op_type.__name__} is not allowed; use + - * / ** or ^", col)
            for group in _CHAINS:
                if op_type in group:
                    first, rest = spine(node, group)
                    return build_chain(first, rest, depth)
            # a power (right-associative): one level per operator
            (fl, cl), (fr, cr) = build(node.left, depth + 1), build(node.right, depth + 1)
            if cl is not None and cr is not None:
                value = fold_binop(op_type, cl, cr, node)
                return (lambda env: value), value
            op = _BINOPS[op_type]
            return (lambda env: op(fl(env), fr(env))), None
        if isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, (ast.USub, ast.UAdd)):
                raise _fail(text, where, f"unary operator {type(node.op).__name__} is not allowed", col)
            operand, const = build(node.operand, depth + 1)
            if isinstance(node.op, ast.UAdd):
                return operand, const
            if const is not None:
                neg = -const
                return (lambda env: neg), neg
            return (lambda env: -operand(env)), None
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise _fail(text, where, "only calls of plain function names are allowed", col)
            fname = node.func.id
            if fname not in FUNCTIONS:
                raise _fail(
                    text,
                    where,
                    f"unknown function {_short(fname)!r}; allowed functions: {', '.join(sorted(FUNCTIONS))}",
                    col,
                )
            attr, arity = FUNCTIONS[fname]
            fn = getattr(xp, attr)
            if node.keywords or len(node.args) != arity:
                raise _fail(text, where, f"{fname}() takes {arity} positional argument(s)", col)
            built = [build(a, depth + 1) for a in node.args]
            args = [b[0] for b in built]
            if all(b[1] is not None for b in built):
                with np.errstate(all="ignore"):
                    value = finite(getattr(np, attr)(*(np.float64(b[1]) for b in built)), node, call=True)
                return (lambda env: value), value
            if arity == 1:
                (a0,) = args
                return (lambda env: fn(a0(env))), None
            return (lambda env: fn(*(a(env) for a in args))), None
        raise _fail(
            text,
            where,
            f"unsupported syntax ({type(node).__name__}); only numbers, names, + - * / ** ^ and "
            "function calls are allowed",
            col,
        )

    fn, _ = build(tree, 0)
    return CompiledExpression(text, tuple(names), fn, frozenset(used), backend, where)


class _Span:
    """A stand-in node for error messages: the columns ``[lo, hi)`` of the parsed text."""

    def __init__(self, lo: int, hi: int) -> None:
        self.col_offset = lo
        self.end_col_offset = hi
        self.end = hi


def expression_names(state_names: Sequence[str]) -> tuple[str, ...]:
    """The variables an uncertainty expression may use: state names, x1..x_np, and t."""
    aliases = tuple(f"x{i + 1}" for i in range(len(state_names)))
    return tuple(dict.fromkeys((*state_names, *aliases, "t")))
