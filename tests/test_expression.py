"""The restricted evaluator: exact arithmetic over batches, and refusal of everything else."""

from __future__ import annotations

import ast
import builtins
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from toolpuppet.core.errors import ExpressionError, ToolpuppetError
from toolpuppet.core.expression import MAX_DEPTH, MAX_LENGTH, compile_expression

rng = np.random.default_rng(1234)
L = rng.uniform(-5.0, 5.0, 257)
X = rng.uniform(-1.0, 1.0, 257)
Z = rng.uniform(0.3, 1.8, 257)
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


# --- the patent's four formulas, bit-exact against numpy on arrays -------------------------------


def test_twist_formula_exact():
    e = compile_expression("2*atan(L)", ["L"])
    np.testing.assert_array_equal(e(L=L), 2 * np.arctan(L))


def test_offset_formula_exact():
    L0 = 0.85
    e = compile_expression("(1/10)*(L/L0)", ["L"], {"L0": L0})
    np.testing.assert_array_equal(e(L=L), (1 / 10) * (L / L0))


def test_side_bend_and_squat_formulas_exact():
    k, m, n = 0.7, 1.3, 0.4
    consts = {"k": k, "m": m, "n": n}
    bend = compile_expression("k*X", ["X", "Z"], consts)
    squat = compile_expression("m*Z - n*X", ["X", "Z"], consts)
    np.testing.assert_array_equal(bend(X=X, Z=Z), k * X)
    np.testing.assert_array_equal(squat(X=X, Z=Z), m * Z - n * X)
    assert bend.names == ("X",) and squat.names == ("Z", "X")


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.integers(1, 20), elements=finite))
def test_formulas_exact_hypothesis(v):
    e = compile_expression("2*atan(L) + (1/10)*(L/L0)", ["L"], {"L0": 1.7})
    np.testing.assert_array_equal(e(L=v), 2 * np.arctan(v) + (1 / 10) * (v / 1.7))


# --- grammar -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        ("1 + 2*3", 7.0),
        ("(1 + 2)*3", 9.0),
        ("2**3**2", 512.0),  # right-associative
        ("-2**2", -4.0),  # unary minus binds looser than **
        ("(-2)**2", 4.0),
        ("2**-1", 0.5),
        ("- -3", 3.0),
        ("+3 - -2", 5.0),
        ("10/4/5", 0.5),  # left-associative
        ("8 - 3 - 2", 3.0),
        ("2*pi", 2 * np.pi),
        ("1e-3*1000", 1.0),
    ],
)
def test_precedence_and_unary(text, expected):
    assert compile_expression(text)() == pytest.approx(expected, rel=0, abs=1e-15)


def test_functions_elementwise():
    v = np.array([-2.0, -0.5, 0.0, 0.5, 2.0])
    w = np.array([1.0, -1.0, 0.25, 0.75, -3.0])
    c = lambda t: compile_expression(t, ["v", "w"])(v=v, w=w)  # noqa: E731
    np.testing.assert_array_equal(c("clamp(v, -1, 1)"), np.clip(v, -1, 1))
    np.testing.assert_array_equal(c("clamp(v, w, 1)"), np.minimum(np.maximum(v, w), 1))
    np.testing.assert_array_equal(c("min(v, w)"), np.minimum(v, w))
    np.testing.assert_array_equal(c("max(v, w, 0)"), np.maximum(np.maximum(v, w), 0))
    np.testing.assert_array_equal(c("min(v, w, 0.1, -v)"), np.min([v, w, np.full(5, 0.1), -v], 0))
    np.testing.assert_array_equal(c("abs(v)"), np.abs(v))
    np.testing.assert_array_equal(c("sqrt(abs(w))"), np.sqrt(np.abs(w)))
    np.testing.assert_array_equal(c("sin(v)*cos(w)"), np.sin(v) * np.cos(w))


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, 7, elements=finite), finite, finite)
def test_clamp_matches_min_max(v, a, b):
    lo, hi = min(a, b), max(a, b)
    e = compile_expression("clamp(v, lo, hi)", ["v"], {"lo": lo, "hi": hi})
    np.testing.assert_array_equal(e(v=v), np.clip(v, lo, hi))


def test_batch_shapes():
    e = compile_expression("k*X", ["X", "Z"], {"k": 2.0})
    assert e(X=0.5, Z=1.0).shape == ()
    assert e(X=np.zeros(4), Z=np.zeros(4)).shape == (4,)
    # an unused variable still sets the batch shape; a constant expression broadcasts too
    assert e(X=1.0, Z=np.zeros(3)).shape == (3,)
    np.testing.assert_array_equal(compile_expression("1/4", ["L"])(L=np.zeros(5)), np.full(5, 0.25))


def test_attributes():
    e = compile_expression("m*Z - n*X", ["X", "Z"], {"m": 1.0, "n": 2.0})
    assert e.text == "m*Z - n*X"
    assert e.variables == ("X", "Z")
    assert e.constants == {"m": 1.0, "n": 2.0}


def test_call_argument_errors():
    e = compile_expression("2*L", ["L"])
    with pytest.raises(ExpressionError, match="'L'"):
        e()
    with pytest.raises(ExpressionError, match="'Q'"):
        e(L=1.0, Q=2.0)


# --- refusals: each names the offending thing (and where) --------------------------------------


@pytest.mark.parametrize(
    "text, names, column",
    [
        ("__import__('os')", ["__import__"], 0),
        ("L.__class__", ["__class__"], 2),
        ("().__class__", ["__class__"], 3),
        ("open('x')", ["open"], 0),
        ("eval('1')", ["eval"], 0),
        ("exec('1')", ["exec"], 0),
        ("L[0]", ["subscript", "L[0]"], 0),
        ("lambda: 1", ["lambda"], 0),
        ("1 if L else 2", ["if"], 2),
        ("L < 2", ["comparison", "<"], 2),
        ("2 * (L >= 1)", ["comparison", ">="], 7),
        ("'abc'", ["string", "abc"], 0),
        ("1 + \"x\"", ["string", "x"], 4),
        ("foo + 1", ["unknown name", "foo", "known names", "L", "L0", "pi"], 0),
        ("2*sinh(L)", ["sinh"], 2),
        ("min(L, key=1)", ["keyword", "key"], 7),
        ("L // 2", ["//"], 2),
        ("L % 2", ["%"], 2),
        ("L and 1", ["and"], 2),
        ("not L", ["not"], 0),
        ("True", ["True"], 0),
        ("1j", ["1j"], 0),
        ("[1, 2]", ["list"], 0),
        ("(L, 1)", ["tuple"], 0),
        ("sin(*L)", ["*L"], 4),
        ("(x := 1)", [":="], 1),
        ("f'{L}'", ["f-string"], 0),
        ("sin", ["sin", "without calling"], 0),
        ("sin(L, L)", ["sin()", "1 argument"], 0),
        ("clamp(L, 0)", ["clamp()", "3 argument"], 0),
        ("max(L)", ["max()", "at least 2"], 0),
        ("L.real(1)", ["L.real"], 0),
        ("2 + ", ["syntax error"], None),
        ("1/0", ["1/0", "not finite"], 0),
        ("L**(2**2000)", ["not finite"], 4),
        ("λ*2", ["'λ'"], 0),
    ],
)
def test_refused_with_named_token(text, names, column):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text, ["L"], {"L0": 1.0})
    msg = str(info.value)
    for name in names:
        assert name in msg, (name, msg)
    if column is not None:
        assert info.value.column == column
        assert f"column {column}" in msg
    assert isinstance(info.value, ToolpuppetError)


def test_overlong_input_refused():
    text = "+".join(["L"] * (MAX_LENGTH // 2 + 1))
    assert len(text) > MAX_LENGTH
    with pytest.raises(ExpressionError, match=rf"too long: {len(text)} characters"):
        compile_expression(text, ["L"])
    ok = "+".join(["sin(L)"] * 57)
    assert MAX_LENGTH - 7 < len(ok) <= MAX_LENGTH
    np.testing.assert_allclose(compile_expression(ok, ["L"])(L=L), 57 * np.sin(L), rtol=1e-13)


@pytest.mark.parametrize(
    "text",
    [
        "(" * (MAX_DEPTH + 1) + "L" + ")" * (MAX_DEPTH + 1),
        "-" * (MAX_DEPTH + 5) + "L",
        "+".join(["L"] * (MAX_DEPTH + 2)),
        "-sin(" * 21 + "-" * 60 + "L" + ")" * 21,
    ],
)
def test_deep_nesting_refused(text):
    assert len(text) <= MAX_LENGTH
    with pytest.raises(ExpressionError, match="nests too deeply"):
        compile_expression(text, ["L"])


def test_moderate_nesting_accepted():
    e = compile_expression("((((L))))*sin(cos(atan(sqrt(abs(L)))))", ["L"])
    np.testing.assert_array_equal(e(L=L), L * np.sin(np.cos(np.arctan(np.sqrt(np.abs(L))))))


@pytest.mark.parametrize(
    "variables, constants, fragment",
    [
        (["sin"], {}, "'sin'"),
        (["L", "L"], {}, "twice"),
        (["L"], {"L": 1.0}, "'L'"),
        (["pi"], {}, "'pi'"),
        (["a b"], {}, "'a b'"),
        ([], {"k": float("nan")}, "'k'"),
        ([], {"k": "1"}, "'k'"),
        ([], {"k": True}, "'k'"),
    ],
)
def test_bad_declarations_refused(variables, constants, fragment):
    with pytest.raises(ExpressionError, match=fragment):
        compile_expression("1", variables, constants)


def test_never_calls_eval_exec_compile(monkeypatch):
    """Only parsing to a syntax tree (ast.parse = compile(..., PyCF_ONLY_AST)) is allowed."""
    real_compile = builtins.compile

    def boom(*a, **k):  # pragma: no cover - must not run
        raise AssertionError("eval/exec called")

    def parse_only(source, filename, mode, flags=0, *a, **k):
        if not flags & ast.PyCF_ONLY_AST:
            raise AssertionError("compile() to code called")
        return real_compile(source, filename, mode, flags, *a, **k)

    monkeypatch.setattr(builtins, "eval", boom)
    monkeypatch.setattr(builtins, "exec", boom)
    monkeypatch.setattr(builtins, "compile", parse_only)
    e = compile_expression("clamp(2*atan(L) - k*L**2, -1, max(L, 0.5))", ["L"], {"k": 0.1})
    np.testing.assert_array_equal(
        e(L=L), np.minimum(np.maximum(2 * np.arctan(L) - 0.1 * L**2, -1), np.maximum(L, 0.5))
    )


_atoms = st.sampled_from(["L", "X", "k", "2", "0.5", "pi"])


@st.composite
def _exprs(draw, depth=0):
    if depth > 3 or draw(st.booleans()):
        return draw(_atoms)
    kind = draw(st.sampled_from(["bin", "neg", "fun"]))
    a = draw(_exprs(depth + 1))
    if kind == "neg":
        return f"-({a})"
    if kind == "fun":
        f = draw(st.sampled_from(["atan", "sin", "cos", "abs"]))
        return f"{f}({a})"
    b = draw(_exprs(depth + 1))
    op = draw(st.sampled_from(["+", "-", "*"]))
    return f"({a}) {op} ({b})"


@settings(max_examples=150, deadline=None)
@given(_exprs(), arrays(np.float64, 5, elements=st.floats(-3, 3)),
       arrays(np.float64, 5, elements=st.floats(-3, 3)))
def test_random_expressions_match_numpy(text, lv, xv):
    """Against a reference evaluation of the same text by numpy-backed Python arithmetic."""
    e = compile_expression(text, ["L", "X"], {"k": 0.3})
    env = {"L": lv, "X": xv, "k": np.float64(0.3), "pi": np.float64(np.pi), "atan": np.arctan,
           "sin": np.sin, "cos": np.cos, "abs": np.abs, "__builtins__": {}}
    ref = np.broadcast_to(eval(text, env), (5,))  # trusted, test-generated text only
    np.testing.assert_allclose(e(L=lv, X=xv), ref, rtol=1e-12, atol=1e-12)


FLOAT_CASES = ["2*atan(L)", "(1/10)*(L/L0)", "k*X - m*L**2 + +X", "-sqrt(L) + abs(X)", "1/X", "X**L",
               "min(L, X, 0.5)", "max(L, X)", "clamp(L*X, -0.2, 0.3)", "sin(X)*cos(L) + pi", "3", "L0*2",
               "sqrt(X)", "L**-1", "(X - L)**0.5"]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FLOAT_CASES),
       st.one_of(st.floats(-5, 5), st.sampled_from([0.0, -0.0, 1.0, -1.0, float("nan")])),
       st.one_of(st.floats(-5, 5), st.sampled_from([0.0, -2.0, 1e-300, float("nan")])))
def test_float_path_equals_the_array_path(text, L, X):
    """evaluate_float (one frame, Python floats) gives evaluate's figure: NaN where it is NaN,
    inf where it is inf (division by zero, a negative square root, an overflow fall back)."""
    e = compile_expression(text, ["L", "X"], {"L0": 0.8, "k": 2.0, "m": 0.5})
    with np.errstate(all="ignore"):
        ref = float(e.evaluate({"L": L, "X": X}))
    got = e.evaluate_float({"L": L, "X": X})
    assert type(got) is float
    if math.isnan(ref):
        assert math.isnan(got)
    else:
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-300)
