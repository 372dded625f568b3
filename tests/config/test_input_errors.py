"""Hostile input (issue 9): every case a user can provoke ends in an LstmacError subclass
whose message names the problem (and where), quickly; valid edge cases still work."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

import lstmac as L
from lstmac.core.expressions import MAX_DEPTH, MAX_LENGTH, compile_expression
from lstmac.core.reference import CustomReference, Doublet, SquareWave, Step

NAMES = ("alpha", "q", "x1", "x2", "t")
ENV = {"alpha": 0.3, "q": -0.2, "x1": 0.3, "x2": -0.2, "t": 1.5}
A = [[-0.32, 0.86], [-0.93, -0.43]]
B = [[-0.02], [-1.16]]
C = [[0.0], [1.0]]


def _expr_error(src: str) -> str:
    start = time.perf_counter()
    with pytest.raises(L.ExpressionError) as info:
        compile_expression(src, NAMES, "uncertainty segment 3")
    assert time.perf_counter() - start < 2.0, "refusing it took too long"
    text = str(info.value)
    assert text.startswith("uncertainty segment 3:")
    return text


# ------------------------------------------------------------------ expressions
@pytest.mark.parametrize(
    "src, fragments",
    [
        ("q + 1/0", ["division by zero in '1/0'", "column 5"]),
        ("q/0", ["division by zero in 'q/0'"]),
        ("0^-1", ["0 raised to a negative power in '0^-1'", "column 1"]),
        ("10**10**10", ["overflows float64", "'10**10**10'"]),
        ("10^10^10", ["overflows float64", "'10^10^10'"]),
        ("q*(-1)^0.5", ["complex", "in '(-1)^0.5'", "column 3"]),
        ("(-8)^(1/3)", ["complex"]),
        ("1e308*10", ["overflows float64", "'1e308*10'"]),
        ("1e999 + q", ["too large for float64", "'1e999'"]),
        ("log(0) + q", ["is -inf (not a finite float64", "'log(0)'"]),
        ("sqrt(-1)*q", ["not a real number", "'sqrt(-1)'"]),
        ("exp(1000)*q", ["is inf (not a finite float64", "'exp(1000)'"]),
        ("max(q, 1/0)", ["division by zero in '1/0'", "column 8"]),
    ],
)
def test_constant_sub_expressions_must_be_finite_and_real(src, fragments):
    text = _expr_error(src)
    for fragment in fragments:
        assert fragment in text


def test_power_tower_of_constants_is_refused_quickly():
    start = time.perf_counter()
    text = _expr_error("10**10**10**10**10")
    assert "overflows float64" in text and time.perf_counter() - start < 0.5


def test_1500_term_flat_sum_works():
    src = "+".join(["q"] * 1500)
    fn = compile_expression(src, NAMES)
    assert float(fn(**ENV)) == pytest.approx(1500 * -0.2)
    assert float(compile_expression(src, NAMES, backend="numpy")(**ENV)) == pytest.approx(1500 * -0.2)


def test_long_sum_beyond_ast_recursion_works_and_keeps_left_to_right_order():
    n = 4999  # ast alone raises RecursionError on this
    fn = compile_expression("+".join(["q"] * n), NAMES)
    acc = -0.2
    for _ in range(n - 1):
        acc = acc + -0.2
    assert float(fn(**ENV)) == acc
    prod = compile_expression("*".join(["x1"] * 2000), NAMES, backend="numpy")
    assert float(prod(**ENV)) == 0.3**2000 or float(prod(**ENV)) == pytest.approx(0.0)


def test_error_deep_inside_a_long_sum_names_its_column():
    text = _expr_error("+".join(["q"] * 3000) + "+1/0")
    assert "division by zero in '1/0'" in text and "column 6001" in text


def test_1500_nested_parentheses_are_refused():
    text = _expr_error("(" * 1500 + "q" + ")" * 1500)
    assert f"parentheses are nested more than {MAX_DEPTH} levels deep" in text and f"column {MAX_DEPTH + 1}" in text


def test_deep_operator_nesting_is_refused():
    text = _expr_error("q^" * 1500 + "q")
    assert f"nested more than {MAX_DEPTH} levels deep" in text


def test_long_run_of_signs_is_refused():
    text = _expr_error("-" * 5000 + "q")
    assert "nested too deeply to parse" in text


def test_very_long_input_is_refused_with_the_limit():
    text = _expr_error("q" * 100_000)
    assert f"100000 characters long; the limit is {MAX_LENGTH}" in text


def test_long_input_error_shows_a_window_not_the_whole_text():
    text = _expr_error("q+" * 2000 + "zz")
    assert "unknown name 'zz'" in text and len(text) < 600


@pytest.mark.parametrize(
    "src, fragment",
    [
        ("q\x00", "unprintable character '\\x00' at column 2"),
        ("q\u200b+1", "unprintable character '\\u200b' at column 2"),
        ("(q + 1", "'(' is never closed at column 1"),
        ("q + 1)", "unmatched ')' at column 6"),
        ("1" * 5000, "invalid syntax"),
        ("0x" + "f" * 300, "too large for float64"),
    ],
)
def test_malformed_text_is_refused(src, fragment):
    assert fragment in _expr_error(src)


@pytest.mark.parametrize(
    "src, fragment",
    [
        ("__import__('os')", "unknown function '__import__'"),
        ("__import__('os').system('true')", "only calls of plain function names"),
        ("q.__class__", "unsupported syntax (Attribute)"),
        ("().__class__", "unsupported syntax (Attribute)"),
        ("().__class__.__bases__[0].__subclasses__()", "only calls of plain function names"),
        ("lambda: q", "unsupported syntax (Lambda)"),
        ("[c for c in ()]", "unsupported syntax (ListComp)"),
        ("{c for c in ()}", "unsupported syntax (SetComp)"),
        ("(c for c in ())", "unsupported syntax (GeneratorExp)"),
        ("(PWNED := 1)", "unsupported syntax (NamedExpr)"),
        ("globals()", "unknown function 'globals'"),
        ("q if q else q", "unsupported syntax (IfExp)"),
        ("f'{q}'", "unsupported syntax (JoinedStr)"),
        ("q; import os", "invalid syntax"),
        ("sin.__globals__", "unsupported syntax (Attribute)"),
    ],
)
def test_code_injection_stays_refused(src, fragment, tmp_path):
    assert fragment in _expr_error(src)


def test_injection_runs_nothing(tmp_path):
    sentinel = tmp_path / "pwned"
    with pytest.raises(L.ExpressionError):
        L.Uncertainty.from_expressions([(0, 1, f"__import__('os').system('touch {sentinel}')")], ("alpha", "q"))
    with pytest.raises(L.ExpressionError):
        compile_expression(f"open('{sentinel}', 'w')", NAMES)
    assert not os.path.exists(sentinel)


def test_python_numbers_never_give_complex_values():
    fn = compile_expression("x1^0.5", NAMES)
    out = fn(**{**ENV, "x1": -0.5})
    assert np.isnan(float(out)) and not np.iscomplexobj(out)


def test_missing_variable_value_is_an_expression_error():
    fn = compile_expression("alpha*q", NAMES, "uncertainty segment 3")
    with pytest.raises(L.ExpressionError, match="no value given for 'alpha'"):
        fn(q=1.0)


def test_valid_constants_still_fold_exactly():
    assert float(compile_expression("2^-1 + 0^0 + (-8)^2 + sin(pi/2)", NAMES)(**ENV)) == 0.5 + 1 + 64 + 1


# ------------------------------------------------------------------------ plants
def _plant(**kw):
    return L.LinearPlant(**{"A_p": A, "B_p": B, "C_p": C, **kw})


@pytest.mark.parametrize(
    "kw, fragment",
    [
        (dict(A_p="abc"), "A_p must be numeric, got the text 'abc'"),
        (dict(A_p=[["1", "0"], ["0", "1"]]), "A_p must be numeric, got text entries"),
        (dict(A_p=None), "A_p must be numeric, got None"),
        (dict(A_p=[[1.0, 2.0], [3.0]]), "A_p is not a numeric matrix (ragged rows?)"),
        (dict(A_p=[[True, False], [False, True]]), "A_p must be numeric, got booleans"),
        (dict(A_p=np.array(A) + 1j), "A_p has complex entries"),
        (dict(B_p=[[None], [1.0]]), "B_p has a non-numeric entry None"),
        (dict(A_p={"a": 1}), "A_p is not a numeric matrix"),
        (dict(A_p=np.ones((2, 2, 2))), "A_p must be a 2-D matrix"),
        (dict(A_p=[[1.0, 2.0, 3.0]]), "A_p must be square"),
        (dict(B_p=np.ones((3, 1))), "B_p must have 2 rows"),
        (dict(C_p=np.ones((3, 1))), "C_p must have 2 rows"),
        (dict(A_p=[[math.nan, 0.0], [0.0, 1.0]]), "A_p contains non-finite entries (inf or NaN): A_p[0, 0] = nan"),
        (dict(B_p=[[math.inf], [1.0]]), "B_p contains non-finite entries (inf or NaN): B_p[0, 0] = inf"),
        (dict(A_p=np.array(A) * 1e300), "A_p has an entry of magnitude 9.3e+299 (A_p[1, 0])"),
        (dict(B_p=np.array(B) * 1e300), "B_p has an entry of magnitude"),
        (dict(C_p=[[1e300], [1.0]]), "C_p has an entry of magnitude 1e+300"),
        (dict(A_p=np.diag([-1.0, -2.0]), B_p=[[1.0], [0.0]]), "(A_p, B_p) is not controllable"),
        (dict(B_p=[[1.0, 1.0], [1.0, 1.0]], C_p=np.eye(2)), "B_p has rank 1 < s = 2"),
        (dict(B_p=np.eye(2), C_p=[[1.0, 1.0], [0.0, 0.0]]), "C_p has rank 1 < s = 2"),
        (dict(B_p=np.zeros((2, 1))), "(A_p, B_p) is not controllable: the controllability matrix has rank 0"),
    ],
)
def test_bad_plant_matrices(kw, fragment):
    with pytest.raises(L.PlantError) as info:
        _plant(**kw)
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    "kw, fragment",
    [
        (dict(state_names=("a", "a")), "state_names must be unique, got ['a', 'a'] (a repeated)"),
        (dict(state_names=("a b", "c")), "state_names entries must be identifiers, got 'a b'"),
        (dict(state_names=("lambda", "c")), "'lambda' is a Python keyword"),
        (dict(state_names=("t", "v")), "reserved (t, xi, pi)"),
        (dict(state_names=("pi", "v")), "reserved (t, xi, pi)"),
        (dict(state_names=("x2", "x1")), "state name 'x2' (state 1) clashes with the expression alias x2"),
        (dict(state_names=("sin", "q")), "state name 'sin' is reserved: it is an expression function"),
        (dict(state_names=("xi1", "q")), "state name 'xi1' is reserved"),
        (dict(state_names="aq"), "state_names must be a list of 2 names, got the string 'aq'"),
        (dict(state_names=(None, "q")), "state_names entries must be identifiers, got None"),
        (dict(state_names=("ﬁ", "q")), "not in Unicode normal form NFKC"),
        (dict(state_units=(1, 2)), "state_units entries must be strings"),
        (dict(input_names=("if",)), "'if' is a Python keyword"),
        (dict(limits={"u_min": 1}), "limits must be an ActuatorLimits or None, got dict"),
        (dict(name=3), "the plant name must be a string"),
    ],
)
def test_bad_plant_names(kw, fragment):
    with pytest.raises(L.PlantError) as info:
        _plant(**kw)
    assert fragment in str(info.value)


def test_default_and_positional_alias_names_are_fine():
    assert _plant(state_names=("x1", "x2")).state_names == ("x1", "x2")
    assert _plant(state_names=("α", "q")).state_names == ("α", "q")


def test_bad_actuator_limits():
    with pytest.raises(L.PlantError, match="actuator limit u_min must be numeric, got the text 'low'"):
        L.ActuatorLimits("low", [1.0], [1.0])
    with pytest.raises(L.PlantError, match="actuator limit u_max contains NaN"):
        L.ActuatorLimits([-1.0], [math.nan], [1.0])


def test_bad_preset_and_plant_objects():
    with pytest.raises(L.PlantError, match="a plant preset name must be a string, got list"):
        L.get_plant([1])
    with pytest.raises(L.PlantError, match="cannot use NoneType as a plant"):
        L.ClosedLoopDesign.from_plant(None)


@pytest.mark.parametrize("scale", [1e-300, 1e-100, 1e-12, 1e12, 1e100])
def test_tiny_or_huge_but_representable_plants_end_in_a_design_or_a_clear_error(scale):
    try:
        design = L.ClosedLoopDesign.from_plant(_plant(A_p=np.array(A) * scale))
    except (L.PlantError, L.DesignError) as exc:
        assert str(exc)
    else:
        assert np.all(np.isfinite(design.K)) and np.max(design.eig_A_m.real) < 0


def test_tiny_input_matrix_is_controllable_up_to_units():
    # controllability does not depend on the units of u: B scaled by 1e-300 is still controllable
    plant = _plant(B_p=np.array(B) * 1e-300)
    with pytest.raises(L.DesignError, match="Riccati solution is inaccurate|not Hurwitz"):
        L.ClosedLoopDesign.from_plant(plant)  # ... but float64 cannot design a gain for such an input


def test_rank_deficient_B_with_one_output_gives_a_design():
    design = L.ClosedLoopDesign.from_plant(_plant(B_p=[[1.0, 1.0], [1.0, 1.0]]))
    assert np.max(design.eig_A_m.real) < 0


def test_transmission_zero_at_s0():
    with pytest.raises(L.PlantError, match="transmission zero at s = 0"):
        L.ClosedLoopDesign.from_plant(_plant(A_p=[[0.0, 1.0], [0.0, 0.0]], B_p=[[0.0], [1.0]], C_p=[[0.0], [1.0]]))


@pytest.mark.parametrize(
    "kw, fragment",
    [
        (dict(Q_lqr="abc"), "Q_lqr must be numeric, got the text 'abc'"),
        (dict(Q_lqr=None), "Q_lqr must be numeric, got None"),
        (dict(Q_lqr=math.inf), "Q_lqr contains non-finite entries"),
        (dict(Q_lqr=1e300), "Q_lqr has an entry of magnitude 1e+300"),
        (dict(R_lqr=1e300), "R_lqr has an entry of magnitude 1e+300"),
        (dict(R_lqr=-1.0), "R_lqr must be positive definite"),
        (dict(R_lqr=1e-300), "the LQR Riccati equation has no stabilising solution"),
        (dict(Q=1j), "Q has complex entries"),
        (dict(Q=[[1.0, 2.0], [3.0]]), "Q is not a numeric matrix (ragged rows?)"),
        (dict(Q=1e300), "Q has an entry of magnitude 1e+300"),
        (dict(K=[[math.nan] * 3]), "K contains non-finite entries"),
        (dict(K="abc"), "K must be numeric, got the text 'abc'"),
        (dict(K=[[1.0, 2.0], [3.0]]), "K is not a numeric matrix (ragged rows?)"),
        (dict(K=[[1e300] * 3]), "K has an entry of magnitude 1e+300"),
        (dict(K=[[0.0, 0.0, 0.0]]), "A_m = A - B K is not Hurwitz"),
    ],
)
def test_bad_design_options(kw, fragment):
    with pytest.raises(L.DesignError) as info:
        L.ClosedLoopDesign.from_plant("b747", **kw)
    assert fragment in str(info.value)


def test_scipy_warnings_do_not_escape_the_design():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # as for a user running with -W error
        with pytest.raises(L.DesignError):
            L.ClosedLoopDesign.from_plant(_plant(A_p=np.array(A) * 1e-300))
        with pytest.raises(L.DesignError):
            L.ClosedLoopDesign.from_plant("b747", Q_lqr=math.inf)


def test_matching_gain_with_bad_matrix():
    with pytest.raises(L.PlantError, match="A_u contains non-finite entries"):
        L.matching_gain(L.b747(), [[math.nan, 0.0], [0.0, 0.0]])
    with pytest.raises(L.PlantError, match="A_u must be numeric"):
        L.matching_gain(L.b747(), "A")


# -------------------------------------------------------------------- bounds
@pytest.mark.parametrize(
    "build, fragment",
    [
        (lambda: Step(0.1, math.nan), "reference t_start must be a finite time in s, got nan"),
        (lambda: Step(0.1, math.inf), "reference t_start must be a finite time in s, got inf"),
        (lambda: Step(0.1, "1"), "reference t_start must be numeric"),
        (lambda: Step(math.nan), "reference amplitude must be finite"),
        (lambda: Step(math.inf), "reference amplitude must be finite"),
        (lambda: Step("0.1"), "reference amplitude must be numeric"),
        (lambda: Step([0.1, 0.2], s=1), "reference amplitude must be a number or a list of 1"),
        (lambda: Step(0.1, s=0), "s must be a positive integer, got 0"),
        (lambda: SquareWave(0.1, math.nan), "square-wave period must be a finite time"),
        (lambda: SquareWave(0.1, -1.0), "square-wave period must be positive"),
        (lambda: SquareWave(0.1, 20.0, math.nan), "t_start must be a finite time"),
        (lambda: Doublet(0.1, 1.0, math.nan), "doublet width must be a finite time"),
        (lambda: Doublet(0.1, math.nan), "t_start must be a finite time"),
        (lambda: CustomReference("log(t)"), "custom reference output 1 is not finite at t = 0 s (r = -inf)"),
        (lambda: CustomReference("1/(t-50)"), "not finite at t = 50 s"),
        (lambda: CustomReference("log(t)", amplitude=0.1), "not finite at t = 0 s"),
        (lambda: CustomReference(5), "custom reference fn must be callable or expression strings, got int"),
        (lambda: CustomReference(lambda t: float(t)), "custom reference fn cannot be evaluated"),
    ],
)
def test_bad_bounds(build, fragment):
    with pytest.raises(L.ConfigError) as info:
        build()
    assert fragment in str(info.value)


def test_reference_expression_errors_are_expression_errors():
    with pytest.raises(L.ExpressionError, match="reference output 1: division by zero"):
        CustomReference("t/0")


def test_nan_start_is_refused_even_past_config_validation():
    from lstmac.config import ReferenceConfig, build_reference

    cfg = ReferenceConfig.model_construct(kind="step", t_start=math.nan)  # validation bypassed
    with pytest.raises(L.ConfigError, match="t_start must be a finite time"):
        build_reference(cfg, 1)


# ------------------------------------------------------------------ uncertainties
N2 = ("alpha", "q")


@pytest.mark.parametrize(
    "pieces, kw, cls, fragment",
    [
        ([(math.nan, 5, "q")], {}, L.ConfigError, "uncertainty segment 0: start must be a finite number, got nan"),
        ([(0, math.nan, "q")], {}, L.ConfigError, "uncertainty segment 0: end must be a finite number, got nan"),
        ([(0, math.inf, "q"), (math.inf, 9, "q")], {}, L.ConfigError, "inf only for the last segment"),
        ([("a", 5, "q")], {}, L.ConfigError, "start must be a number, got 'a'"),
        ([(0, 5, None)], {}, L.ConfigError, "the expression must be a string"),
        ([(0, 5)], {}, L.ConfigError, "must be (start, end, expression), got (0, 5)"),
        ("abc", {}, L.ConfigError, "got the string 'abc'"),
        ([(0, 5, "q")], {"scale": math.nan}, L.ConfigError, "uncertainty scale must be a finite number"),
        ([(0, 5, "q")], {"m": 0}, L.ConfigError, "m must be a positive integer, got 0"),
        ([(0, 5, "q + 1/0")], {}, L.ExpressionError, "uncertainty segment 0 [0.0, 5.0): division by zero in '1/0'"),
        ([(0, 5, "q*(-1)^0.5")], {}, L.ExpressionError, "complex"),
    ],
)
def test_bad_uncertainty_schedules(pieces, kw, cls, fragment):
    with pytest.raises(cls) as info:
        L.Uncertainty.from_expressions(pieces, N2, **kw)
    assert fragment in str(info.value)


def test_uncertainty_state_too_short():
    unc = L.Uncertainty.from_expressions([(0, 5, "q")], N2)
    with pytest.raises(L.ConfigError, match="the state needs at least 2 entries"):
        unc(np.array([0.3]), 1.0)


def test_bad_linear_term():
    with pytest.raises(L.ConfigError, match="K_u must be numeric"):
        L.Uncertainty.none().plus_linear("abc")
