"""Property-based fuzzing of the two places where users hand lstmac raw input (issue 9).

(a) plant matrices -> ``LinearPlant`` -> ``ClosedLoopDesign.from_plant``: every example ends
    in a valid design (K finite, A_m Hurwitz, P finite and positive definite) or an
    :class:`lstmac.LstmacError`, never another exception;
(b) uncertainty expressions -> ``Uncertainty.from_expressions`` and evaluation at a few
    states: a real float64 (finite when the expression is constant) or an
    :class:`lstmac.ExpressionError` (ConfigError for a malformed schedule), never another
    exception, never code executed, never a hang (hypothesis deadline).

``EXAMPLES`` counts the examples each target ran; run with ``-s`` to see the counts
(``pytest -q -s -p no:xdist tests/test_fuzz.py``).  ``LSTMAC_FUZZ_SCALE=10`` runs ten times
as many examples per target.
"""

from __future__ import annotations

import atexit
import math
import os
import tempfile
from collections import Counter

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import lstmac as L  # noqa: E402
from lstmac.core.expressions import compile_expression, expression_names  # noqa: E402

STATE_NAMES = ("alpha", "q")
NAMES = expression_names(STATE_NAMES)
STATES = (np.array([0.3, -0.2]), np.array([0.0, 0.0]), np.array([-1.5, 2.0]))

EXAMPLES: Counter[str] = Counter()
# the sizes of the targets: together about 30 s on one core (plants ~12 s, grammar ~7 s, deep ~5 s)
_SCALE = float(os.environ.get("LSTMAC_FUZZ_SCALE", "1"))  # e.g. 10 for a longer fuzzing session
MAX_EXAMPLES = {
    k: max(1, int(v * _SCALE))
    for k, v in {"plants": 1500, "tokens": 3000, "grammar": 1000, "deep": 300, "injection": 600}.items()
}

FUZZ = dict(
    deadline=2000,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)

# where an injected command would leave its mark
_SENTINEL_DIR = tempfile.mkdtemp(prefix="lstmac-fuzz-")
SENTINEL = os.path.join(_SENTINEL_DIR, "pwned")
PWNED = False  # an injected globals() write would flip it


def _report() -> None:
    if EXAMPLES:
        print("\nfuzz examples per target: " + ", ".join(f"{k} {v}" for k, v in sorted(EXAMPLES.items())))


atexit.register(_report)


# --------------------------------------------------------------------------- (a) plants
_FLOATS = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
_SMALL_INTS = st.integers(-3, 3).map(float)
_EXTREME = st.sampled_from(
    [1e300, -1e300, 1e150, 1e100, -1e100, 1e-300, -1e-300, 1e-150, 5e-324, 1.7976931348623157e308, 1e15, 1e-15]
)
_NONFINITE = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def _matrix(draw: st.DrawFn, rows: int, cols: int) -> object:
    kind = draw(
        st.sampled_from(
            ["dense"] * 12 + ["ints"] * 4 + ["zero", "rank1", "scaled", "extreme", "nonfinite", "ragged", "junk"]
        )
    )
    size = rows * cols
    if kind == "zero":
        return np.zeros((rows, cols))
    if kind == "rank1":
        u = np.array(draw(st.lists(_SMALL_INTS, min_size=rows, max_size=rows)))
        v = np.array(draw(st.lists(_FLOATS, min_size=cols, max_size=cols)))
        return np.outer(u, v)
    if kind == "ragged":
        return [draw(st.lists(_FLOATS, min_size=1, max_size=cols + 1)) for _ in range(rows)]
    if kind == "junk":
        return draw(
            st.sampled_from(
                [
                    None,
                    "abc",
                    [["1", "2"]],
                    [[True]],
                    [[1j]],
                    {"a": 1},
                    [[None]],
                    3.0,
                    [],
                    [[[1.0]]],
                    np.ones((rows, cols, 2)),
                    object(),
                    np.ones((rows, cols)) + 0j,
                ]
            )
        )
    values = _SMALL_INTS if kind == "ints" else _FLOATS
    if kind == "extreme":
        values = st.one_of(_FLOATS, _EXTREME, st.just(0.0))
    M = np.array(draw(st.lists(values, min_size=size, max_size=size))).reshape(rows, cols)
    if kind == "nonfinite":
        M.flat[draw(st.integers(0, size - 1))] = draw(_NONFINITE)
    if kind == "scaled":
        M = M * draw(st.sampled_from([1e-300, 1e-100, 1e-12, 1e12, 1e100, 1e300]))
    return M


@st.composite
def plants(draw: st.DrawFn) -> dict:
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    s = draw(st.integers(1, m)) if draw(st.integers(0, 5)) else draw(st.integers(1, 3))
    # mostly consistent shapes, sometimes wrong ones
    rows_B = n if draw(st.integers(0, 9)) else draw(st.integers(1, 5))
    rows_C = n if draw(st.integers(0, 9)) else draw(st.integers(1, 5))
    cols_A = n if draw(st.integers(0, 9)) else draw(st.integers(1, 5))
    return {"A_p": draw(_matrix(n, cols_A)), "B_p": draw(_matrix(rows_B, m)), "C_p": draw(_matrix(rows_C, s))}


_WEIGHT = st.one_of(
    st.floats(-1, 100, allow_nan=False),
    _EXTREME,
    _NONFINITE,
    st.sampled_from([None, "1", True, 1j, [1.0, 2.0], [[1.0, 2.0], [3.0]], [[1.0, 2.0], [0.0, 1.0]]]),
)


@st.composite
def weights(draw: st.DrawFn) -> dict:
    """Design options: mostly the defaults, sometimes hostile weights or a given gain K."""
    out = {}
    for key in ("Q_lqr", "R_lqr", "Q"):
        if not draw(st.integers(0, 5)):
            out[key] = draw(_WEIGHT)
    if not draw(st.integers(0, 7)):
        out["K"] = draw(
            st.one_of(
                _WEIGHT,
                st.lists(_FLOATS, min_size=1, max_size=6),
                st.lists(st.one_of(_FLOATS, _EXTREME, _NONFINITE), min_size=3, max_size=3),
            )
        )
    return out


@pytest.mark.filterwarnings("error")  # a warning would be an exception for a user running with -W error
@settings(max_examples=MAX_EXAMPLES["plants"], **FUZZ)
@given(plants(), weights())
def test_fuzz_plant_matrices_end_in_a_design_or_an_lstmac_error(kw, options):
    EXAMPLES["plants"] += 1
    try:
        plant = L.LinearPlant(**kw)
        design = L.ClosedLoopDesign.from_plant(plant, **options)
    except L.LstmacError as exc:
        assert str(exc)  # a message that names the problem
        return
    assert np.all(np.isfinite(design.K))
    assert np.all(np.isfinite(design.A_m))
    assert np.max(np.linalg.eigvals(design.A_m).real) < 0
    assert np.all(np.isfinite(design.P))
    assert np.linalg.eigvalsh(design.P).min() > 0


# ---------------------------------------------------------------------- (b) expressions
_ALLOWED = [
    "alpha",
    "q",
    "x1",
    "x2",
    "t",
    "pi",
    "0",
    "1",
    "2",
    "0.5",
    "10",
    "1e308",
    "1e-320",
    "3.5e2",
    "0x1f",
    "1_000",
    "+",
    "-",
    "*",
    "/",
    "^",
    "**",
    "(",
    ")",
    "(",
    ")",
    ",",
    " ",
    "sin(",
    "cos(",
    "exp(",
    "log(",
    "sqrt(",
    "abs(",
    "tan(",
    "min(",
    "max(",
    "sign(",
    "arcsin(",
    "cosh(",
]
_HOSTILE = [
    "__import__",
    "'os'",
    ".",
    "__class__",
    "lambda",
    ":",
    "[",
    "]",
    "for",
    "in",
    "if",
    "else",
    "%",
    "//",
    "@",
    "<",
    "==",
    "and",
    "not",
    "~",
    "|",
    "&",
    "<<",
    ";",
    "\x00",
    "\n",
    "\t",
    "#",
    "$",
    "`",
    "{",
    "}",
    "1j",
    "...",
    "None",
    "True",
    "=",
    ":=",
    "\\",
    '"',
    "'",
    "ｑ",
    "α",
    "\u200b",
    "\xa0",
    "yield",
    "await",
    "*",
    "**",
    "exec(",
    "eval(",
    "open(",
    "globals()",
    "9" * 400,
    "1e999",
    "0" * 50 + "1",
    "f'{q}'",
]
_TOKENS = st.sampled_from(_ALLOWED + _HOSTILE)


def _check_expression(expr: object, segments=None) -> str:
    """Build a schedule from ``expr`` and evaluate it; returns 'ok' or the error class name."""
    try:
        unc = L.Uncertainty.from_expressions(segments or [(0, 10, expr)], STATE_NAMES)
    except L.ExpressionError as exc:
        text = str(exc)
        assert text.startswith("uncertainty segment 0")
        return "ExpressionError"
    except L.ConfigError:
        return "ConfigError"
    compiled = compile_expression(expr, NAMES, "uncertainty segment 0 [0.0, 10.0)") if isinstance(expr, str) else None
    constant = compiled is not None and not compiled.used
    # the public host call (JAX) at one state, the NumPy path at a batch of states and two times
    out = np.asarray(unc(STATES[0], 0.0))
    assert out.shape == (1,) and out.dtype == np.float64, (expr, out)
    assert np.all(np.isfinite(out)) or not constant, (expr, out)
    with np.errstate(all="ignore"):
        for t in (0.0, 3.5):
            batch = unc.segments[0].fn.numpy(np.stack(STATES), t)
            assert batch.shape == (len(STATES), 1) and batch.dtype == np.float64, (expr, batch)
            assert np.all(np.isfinite(batch)) or not constant, (expr, batch)
    return "ok"


def _no_side_effects() -> None:
    assert not os.path.exists(SENTINEL), "an expression executed code"
    assert PWNED is False, "an expression changed a global"


@pytest.mark.filterwarnings("error")
@settings(max_examples=MAX_EXAMPLES["tokens"], **FUZZ)
@given(st.lists(_TOKENS, min_size=1, max_size=40).map("".join))
def test_fuzz_random_token_strings(expr):
    EXAMPLES["tokens"] += 1
    _check_expression(expr)
    _no_side_effects()


def _grammar() -> st.SearchStrategy[str]:
    leaf = st.one_of(
        st.sampled_from(["alpha", "q", "x1", "x2", "t", "pi"]),
        st.floats(0, 1e6, allow_nan=False, allow_infinity=False).map(repr),
        st.sampled_from(["0", "1", "2", "10", "0.5", "1e308", "1e-300", "-1"]),
    )

    def extend(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        binop = st.tuples(inner, st.sampled_from(["+", "-", "*", "/", "^", "**"]), inner).map(
            lambda p: f"{p[0]}{p[1]}{p[2]}"
        )
        unary = st.tuples(st.sampled_from(["-", "+"]), inner).map("".join)
        paren = inner.map(lambda e: f"({e})")
        call1 = st.tuples(
            st.sampled_from(
                [
                    "sin",
                    "cos",
                    "tan",
                    "exp",
                    "log",
                    "sqrt",
                    "abs",
                    "tanh",
                    "sinh",
                    "cosh",
                    "arcsin",
                    "arccos",
                    "arctan",
                    "sign",
                ]
            ),
            inner,
        ).map(lambda p: f"{p[0]}({p[1]})")
        call2 = st.tuples(st.sampled_from(["min", "max"]), inner, inner).map(lambda p: f"{p[0]}({p[1]}, {p[2]})")
        return st.one_of(binop, unary, paren, call1, call2)

    return st.recursive(leaf, extend, max_leaves=30)


@pytest.mark.filterwarnings("error")
@settings(max_examples=MAX_EXAMPLES["grammar"], **FUZZ)
@given(_grammar())
def test_fuzz_grammar_expressions_evaluate_or_are_refused(expr):
    EXAMPLES["grammar"] += 1
    result = _check_expression(expr)
    assert result in ("ok", "ExpressionError")
    _no_side_effects()


@st.composite
def _deep(draw: st.DrawFn) -> str:
    n = draw(st.integers(1, 6000))
    shape = draw(st.sampled_from(["parens", "signs", "tower", "calls", "sum", "product", "mixed", "long", "junk"]))
    if shape == "parens":
        return "(" * n + "q" + ")" * n
    if shape == "signs":
        return "-" * n + "q"
    if shape == "tower":
        return "q^" * n + "q"
    if shape == "calls":
        return "sin(" * n + "q" + ")" * n
    if shape == "sum":
        return "+".join(["q"] * n)
    if shape == "product":
        return "*".join(["q"] * min(n, 2000))
    if shape == "mixed":
        return "+".join(["-q*x1^2"] * (n // 4 + 1)) + draw(
            st.sampled_from(["", "+1/0", "+(lambda: 1)", "+sin(", "+zz"])
        )
    if shape == "long":
        return draw(st.sampled_from(["q", "1", "+", " "])) * (n * 5)
    return "".join(draw(st.lists(_TOKENS, min_size=100, max_size=600)))


@pytest.mark.filterwarnings("error")
@settings(max_examples=MAX_EXAMPLES["deep"], **FUZZ)
@given(_deep())
def test_fuzz_deep_nesting_and_long_input_never_crash_or_hang(expr):
    EXAMPLES["deep"] += 1
    _check_expression(expr)
    _no_side_effects()


_INJECTIONS = [
    f"__import__('os').system('touch {SENTINEL}')",
    f"open('{SENTINEL}', 'w')",
    "globals().__setitem__('PWNED', True)",
    "exec('import os')",
    "eval('1')",
    "compile('1', '', 'eval')",
    "breakpoint()",
    "().__class__.__bases__[0].__subclasses__()",
    "[c for c in ().__class__.__base__.__subclasses__()]",
    "(lambda: __import__('os'))()",
    "q.__class__",
    "sin.__globals__",
    "x1.real",
    "__builtins__",
    "getattr(q, '__class__')",
    "vars()",
    "locals()",
    "type(q)",
    "q if __import__('os') else q",
    "{**globals()}",
    "(PWNED := True)",
    "sin(q)(1)",
    "abs.__call__(q)",
    "__import__",
    "f'{__import__(\"os\")}'",
    "[].append",
    "q;import os",
    "import os",
    "q\nimport os",
    "#",
    "'\\x00'",
]


@pytest.mark.filterwarnings("error")
@settings(max_examples=MAX_EXAMPLES["injection"], **FUZZ)
@given(
    st.sampled_from(_INJECTIONS),
    st.sampled_from(["", "q + ", "sin(", "-", "(q)*"]),
    st.sampled_from(["", ")", " + q", "*0"]),
)
def test_fuzz_injection_attempts_are_refused_and_run_nothing(payload, prefix, suffix):
    EXAMPLES["injection"] += 1
    assert _check_expression(prefix + payload + suffix) == "ExpressionError"
    _no_side_effects()
