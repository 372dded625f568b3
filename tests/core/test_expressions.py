import math

import numpy as np
import pytest

from lstmac import ExpressionError
from lstmac.core.expressions import compile_expression

NAMES = ("alpha", "q", "x1", "x2", "t")


@pytest.mark.parametrize(
    "src, expected",
    [
        ("0.1*x1*x2", 0.1 * 0.3 * -0.2),
        ("0.1*abs(x2)^x1", 0.1 * abs(-0.2) ** 0.3),
        ("0.1*abs(x2)**x1", 0.1 * abs(-0.2) ** 0.3),
        ("-x1*x2*(2*tan(2*x1*x2) + x2^2)", -0.3 * -0.2 * (2 * math.tan(2 * 0.3 * -0.2) + 0.04)),
        (
            "sqrt(cos(q)^2) + exp(alpha) - log(2) + tanh(t) + sin(pi)",
            abs(math.cos(-0.2)) + math.exp(0.3) - math.log(2) + math.tanh(1.5) + math.sin(math.pi),
        ),
        ("max(x1, x2) - min(x1, x2)", 0.5),
        ("+x1 - -x2", 0.1),
    ],
)
def test_expressions_evaluate_like_numpy(src, expected):
    env = {"alpha": 0.3, "q": -0.2, "x1": 0.3, "x2": -0.2, "t": 1.5}
    jax_val = float(compile_expression(src, NAMES)(**env))
    np_val = float(compile_expression(src, NAMES, backend="numpy")(**env))
    assert jax_val == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert np_val == pytest.approx(expected, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize(
    "src, message",
    [
        ("x1*", "invalid syntax"),
        ("x1 + y", "unknown name 'y'"),
        ("foo(x1)", "unknown function 'foo'"),
        ("__import__('os').system('ls')", "only calls of plain function names"),
        ("__import__('os')", "unknown function '__import__'"),
        ("x1.real", "unsupported syntax"),
        ("x1[0]", "unsupported syntax"),
        ("lambda: 1", "unsupported syntax"),
        ("x1 if x2 else 1", "unsupported syntax"),
        ("x1 < x2", "unsupported syntax"),
        ("'abc'", "only numbers"),
        ("sin(x1, x2)", "takes 1 positional"),
        ("sin", "must be called"),
        ("x1 % 2", "operator Mod is not allowed"),
        ("", "empty"),
    ],
)
def test_bad_expressions_give_clear_errors(src, message):
    with pytest.raises(ExpressionError, match=message):
        compile_expression(src, NAMES, "uncertainty segment 3")


def test_error_names_the_place_and_column():
    with pytest.raises(ExpressionError) as info:
        compile_expression("x1 + zz", NAMES, "uncertainty segment 3")
    text = str(info.value)
    assert text.startswith("uncertainty segment 3:") and "column 6" in text and "allowed names" in text


def test_vectorised_numpy_backend():
    fn = compile_expression("x1*x2", NAMES, backend="numpy")
    out = fn(x1=np.arange(3.0), x2=np.ones(3))
    assert np.array_equal(out, np.arange(3.0))
