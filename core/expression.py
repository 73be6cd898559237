"""A restricted arithmetic evaluator for posture functions written in configuration.

An expression such as ``"2*atan(L)"`` or ``"m*Z - n*X"`` is parsed **once** into a tree of
closures over numpy ufuncs, then evaluated many times over batches (each parameter a scalar or an
array of shape (N,); the result broadcasts like numpy arithmetic). A twin tree of closures over
Python floats and :mod:`math` evaluates one frame (`Expression.evaluate_float`), where numpy's
per-call cost would dominate; wherever float arithmetic would part from numpy's (a division by
zero, a negative square root, an overflow, a NaN) that frame is evaluated by the numpy tree.

The grammar is that of Python arithmetic, restricted to:

* numbers (int/float literals; booleans, complex, strings refused),
* binary ``+ - * / **``, unary ``+ -``, parentheses,
* names: the caller's *variables* (bound at each call), the caller's *constants* (bound at compile
  time, e.g. L0, k, m, n from a tool profile) and the built-in constant ``pi``,
* calls of ``atan sin cos sqrt abs`` (one argument), ``min max`` (two or more, elementwise) and
  ``clamp(x, lo, hi)`` = min(max(x, lo), hi).

The source is parsed with :func:`ast.parse` (a parser only: nothing is executed) and every node is
checked against a whitelist while it is compiled into closures; ``eval``/``exec``/``compile`` are
never applied to the source. Anything else — attribute access, subscripts, calls of anything not
listed, keyword arguments, comparisons, boolean operators, conditionals, lambdas, strings, unknown
names, non-ASCII text, text longer than :data:`MAX_LENGTH` characters or nested deeper than
:data:`MAX_DEPTH` — raises :class:`~toolpuppet.core.errors.ExpressionError` naming the offending
token and its 0-based column.

Arithmetic follows numpy float64 semantics at evaluation (``1/x`` at x = 0 gives inf, ``sqrt(-1)``
gives nan, with numpy's usual RuntimeWarning). A constant sub-expression that is not finite (e.g.
``1/0``) is refused at compile time.
"""

from __future__ import annotations

import ast
import math
import operator
import warnings
from collections.abc import Callable, Iterable, Mapping
from functools import reduce

import numpy as np

from .errors import ExpressionError

__all__ = [
    "MAX_LENGTH",
    "MAX_DEPTH",
    "FUNCTIONS",
    "BUILTIN_CONSTANTS",
    "Expression",
    "compile_expression",
]

MAX_LENGTH = 400
"""Longest accepted expression text, in characters."""

MAX_DEPTH = 100
"""Deepest accepted nesting, of the syntax tree (operations, calls, unary signs: a chain of n
binary operations counts n) and of parentheses alike. A realistic posture formula needs < 20; the
bound keeps the recursive compiler and evaluator far from Python's recursion limit."""

BUILTIN_CONSTANTS: dict[str, float] = {"pi": float(np.pi)}


def _clamp(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


# name -> (numpy implementation, min args, max args or None for unbounded)
FUNCTIONS: dict[str, tuple[Callable[..., np.ndarray], int, int | None]] = {
    "atan": (np.arctan, 1, 1),
    "sin": (np.sin, 1, 1),
    "cos": (np.cos, 1, 1),
    "sqrt": (np.sqrt, 1, 1),
    "abs": (np.abs, 1, 1),
    "min": (lambda *a: reduce(np.minimum, a), 2, None),
    "max": (lambda *a: reduce(np.maximum, a), 2, None),
    "clamp": (_clamp, 3, 3),
}

def _nan_in(a) -> bool:
    return any(x != x for x in a)


# `FUNCTIONS` on Python floats, NaN propagating as numpy's minimum/maximum do
_FLOAT_FUNCTIONS: dict[str, Callable[..., float]] = {
    "atan": math.atan, "sin": math.sin, "cos": math.cos, "sqrt": math.sqrt, "abs": abs,
    "min": lambda *a: math.nan if _nan_in(a) else min(a),
    "max": lambda *a: math.nan if _nan_in(a) else max(a),
    "clamp": lambda x, lo, hi: math.nan if _nan_in((x, lo, hi)) else min(max(x, lo), hi),
}
_FLOAT_OPS: dict[type, Callable] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
    ast.Pow: operator.pow, ast.UAdd: operator.pos, ast.USub: operator.neg,
}

_BINOPS: dict[type, tuple[Callable, str]] = {
    ast.Add: (np.add, "+"),
    ast.Sub: (np.subtract, "-"),
    ast.Mult: (np.multiply, "*"),
    ast.Div: (np.true_divide, "/"),
    ast.Pow: (np.power, "**"),
}
_UNARYOPS: dict[type, tuple[Callable, str]] = {
    ast.UAdd: (np.positive, "+"),
    ast.USub: (np.negative, "-"),
}
# operator symbols of refused operators, for the error message
_REFUSED_OPS: dict[type, str] = {
    ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>",
    ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&", ast.Invert: "~", ast.Not: "not",
    ast.And: "and", ast.Or: "or", ast.Eq: "==", ast.NotEq: "!=", ast.Lt: "<", ast.LtE: "<=",
    ast.Gt: ">", ast.GtE: ">=", ast.Is: "is", ast.IsNot: "is not", ast.In: "in",
    ast.NotIn: "not in",
}
_NODE_WORDS: dict[type, str] = {
    ast.Lambda: "lambda", ast.IfExp: "conditional expression ('if ... else')",
    ast.Tuple: "tuple", ast.List: "list", ast.Dict: "dict", ast.Set: "set",
    ast.ListComp: "comprehension", ast.SetComp: "comprehension", ast.DictComp: "comprehension",
    ast.GeneratorExp: "generator expression", ast.NamedExpr: "assignment expression ':='",
    ast.Starred: "starred argument", ast.JoinedStr: "f-string", ast.Await: "await",
    ast.Yield: "yield", ast.YieldFrom: "yield", ast.Slice: "slice",
}

# A compiled node: a closure env -> value over arrays, its twin over floats, plus the folded value
# when the node is constant.
_Fn = Callable[[Mapping[str, np.ndarray]], np.ndarray]


class Expression:
    """A compiled expression; call it with the variables as keywords: ``expr(L=np.array([...]))``.

    Attributes: ``text`` (the source), ``names`` (the variables it actually uses, in order of first
    appearance), ``variables`` (all variables it accepts), ``constants`` (the compile-time constants
    it was given, built-ins excluded).
    """

    __slots__ = ("text", "names", "variables", "constants", "_fn", "_ffn")

    def __init__(self, text, names, variables, constants, fn, ffn) -> None:
        self.text: str = text
        self.names: tuple[str, ...] = names
        self.variables: tuple[str, ...] = variables
        self.constants: dict[str, float] = constants
        self._fn: _Fn = fn
        self._ffn = ffn

    def __call__(self, **values) -> np.ndarray:
        return self.evaluate(values)

    def evaluate(self, values: Mapping[str, object]) -> np.ndarray:
        """Evaluate with `values` (name → scalar or array). Extra *declared* variables are
        allowed (they only widen the broadcast shape); undeclared names or missing used ones
        raise ExpressionError. Returns a float ndarray of the broadcast shape of all values."""
        unknown = [k for k in values if k not in self.variables]
        if unknown:
            raise ExpressionError(
                f"unknown parameter {unknown[0]!r} passed to expression {self.text!r}; "
                f"it accepts: {', '.join(self.variables) or '(none)'}",
                text=self.text, token=unknown[0],
            )
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ExpressionError(
                f"missing value for parameter {missing[0]!r} of expression {self.text!r}",
                text=self.text, token=missing[0],
            )
        env = {k: np.asarray(v, dtype=float) for k, v in values.items()}
        out = np.asarray(self._fn(env), dtype=float)
        shape = np.broadcast_shapes(out.shape, *(v.shape for v in env.values()))
        if out.shape != shape:
            out = np.broadcast_to(out, shape).copy()
        return out

    def evaluate_float(self, values: Mapping[str, float]) -> float:
        """One frame: `evaluate` of float values (every used variable given, as `FunctionMap`
        does) on Python floats, the same figure to rounding; frames where float arithmetic would
        part from numpy's are evaluated on arrays."""
        try:
            out = self._ffn(values)
        except (ArithmeticError, ValueError):
            out = None
        if type(out) is not float or not math.isfinite(out):
            with np.errstate(all="ignore"):
                out = float(self._fn({k: np.float64(v) for k, v in values.items()}))
        return out

    def __repr__(self) -> str:
        return f"Expression({self.text!r}, names={self.names!r})"


def compile_expression(
    text: str,
    variables: Iterable[str] = (),
    constants: Mapping[str, float] | None = None,
) -> Expression:
    """Parse and check `text` once; return an :class:`Expression` over `variables`.

    `constants` (name → finite number) are folded in at compile time; ``pi`` is always known.
    A variable or constant may not shadow a function name, and a variable may not also be a
    constant. Raises ExpressionError on anything outside the grammar (see the module docstring).
    """
    if not isinstance(text, str):
        raise ExpressionError(f"expression must be a string, got {type(text).__name__}")
    variables = tuple(variables)
    consts = _check_names(variables, constants or {})
    _check_text(text)
    tree = _parse(text)
    _check_depth(tree, text)
    compiler = _Compiler(text, variables, consts)
    fn, ffn, value = compiler.compile(tree.body)
    user_consts = {k: float(v) for k, v in consts.items() if k not in BUILTIN_CONSTANTS}
    return Expression(text, tuple(compiler.used), variables, user_consts, fn, ffn)


# --------------------------------------------------------------------------------------------
# checks before parsing


def _check_names(variables: tuple[str, ...], constants: Mapping[str, float]) -> dict[str, np.float64]:
    seen: set[str] = set()
    for v in variables:
        if not isinstance(v, str) or not v.isidentifier() or not v.isascii():
            raise ExpressionError(f"variable name {v!r} is not an ASCII identifier", token=str(v))
        if v in seen:
            raise ExpressionError(f"variable {v!r} declared twice", token=v)
        if v in FUNCTIONS:
            raise ExpressionError(f"variable {v!r} would shadow the function {v}()", token=v)
        if v in constants or v in BUILTIN_CONSTANTS:
            raise ExpressionError(f"{v!r} is both a variable and a constant", token=v)
        seen.add(v)
    out: dict[str, np.float64] = {k: np.float64(v) for k, v in BUILTIN_CONSTANTS.items()}
    for k, v in constants.items():
        if not isinstance(k, str) or not k.isidentifier() or not k.isascii():
            raise ExpressionError(f"constant name {k!r} is not an ASCII identifier", token=str(k))
        if k in FUNCTIONS:
            raise ExpressionError(f"constant {k!r} would shadow the function {k}()", token=k)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ExpressionError(f"constant {k!r} must be a number, got {type(v).__name__}", token=k)
        if not np.isfinite(v):
            raise ExpressionError(f"constant {k!r} must be finite, got {v!r}", token=k)
        out[k] = np.float64(v)
    return out


def _check_text(text: str) -> None:
    if len(text) > MAX_LENGTH:
        raise ExpressionError(
            f"expression too long: {len(text)} characters (at most {MAX_LENGTH})", text=text
        )
    for i, ch in enumerate(text):
        if not (ch.isascii() and (ch.isprintable() or ch in " \t\n")):
            raise ExpressionError(
                f"character {ch!r} at column {i} is not allowed (printable ASCII only)",
                text=text, column=i, token=ch,
            )
    if not text.strip():
        raise ExpressionError("empty expression", text=text)
    depth = 0
    for i, ch in enumerate(text):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if depth > MAX_DEPTH:
            raise ExpressionError(
                f"expression nests too deeply: more than {MAX_DEPTH} parentheses at column {i}",
                text=text, column=i, token="(",
            )


def _parse(text: str) -> ast.Expression:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. SyntaxWarning for '1 is 1': refused below anyway
            return ast.parse(text, mode="eval")
    except SyntaxError as e:
        col = _column_of(text, e.lineno or 1, (e.offset or 1) - 1)
        near = text[col:col + 10] if col is not None else ""
        raise ExpressionError(
            f"syntax error at column {col}: {e.msg} (near {near!r}) in {text!r}",
            text=text, column=col, token=near or None,
        ) from None
    except (RecursionError, MemoryError, ValueError) as e:
        raise ExpressionError(
            f"expression nests too deeply or cannot be parsed ({type(e).__name__})", text=text
        ) from None


def _check_depth(tree: ast.AST, text: str) -> None:
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            col = _node_column(text, node)
            raise ExpressionError(
                f"expression nests too deeply (more than {MAX_DEPTH} levels) at column {col}",
                text=text, column=col,
            )
        stack.extend(
            (child, depth + 1)
            for child in ast.iter_child_nodes(node)
            if not isinstance(child, (ast.operator, ast.unaryop, ast.cmpop, ast.boolop,
                                      ast.expr_context))
        )


def _column_of(text: str, lineno: int, col: int) -> int:
    """Absolute 0-based offset of (1-based line, 0-based column) in `text` (ASCII text)."""
    lines = text.split("\n")
    lineno = min(max(lineno, 1), len(lines))
    return sum(len(line) + 1 for line in lines[: lineno - 1]) + max(col, 0)


def _node_column(text: str, node: ast.AST) -> int | None:
    if not hasattr(node, "lineno"):
        return None
    return _column_of(text, node.lineno, node.col_offset)


def _node_end(text: str, node: ast.AST) -> int:
    return _column_of(text, node.end_lineno, node.end_col_offset)


# --------------------------------------------------------------------------------------------
# compilation into closures


class _Compiler:
    def __init__(self, text: str, variables: tuple[str, ...], constants: dict[str, np.float64]):
        self.text = text
        self.variables = variables
        self.constants = constants
        self.used: list[str] = []

    # -- errors ------------------------------------------------------------------------------
    def _fail(self, what: str, node: ast.AST | None = None, *, column: int | None = None,
              token: str | None = None, hint: str = "") -> ExpressionError:
        if column is None and node is not None:
            column = _node_column(self.text, node)
        where = f" at column {column}" if column is not None else ""
        shown = self.text if len(self.text) <= 80 else self.text[:72] + " ..."
        return ExpressionError(
            f"{what}{where} in {shown!r}{'; ' + hint if hint else ''}",
            text=self.text, column=column, token=token,
        )

    def _segment(self, node: ast.AST) -> str:
        return ast.get_source_segment(self.text, node) or type(node).__name__

    def _op_column(self, left: ast.AST, right: ast.AST, symbol: str) -> int | None:
        """Column of `symbol` in the text between two operands (skipping parentheses)."""
        start, stop = _node_end(self.text, left), _node_column(self.text, right)
        i = self.text.find(symbol, start, stop)
        return i if i >= 0 else _node_column(self.text, left)

    def _known_names(self) -> str:
        names = [*self.variables, *sorted(self.constants)]
        return "known names: " + ", ".join(names) + "; functions: " + ", ".join(FUNCTIONS)

    # -- nodes ---------------------------------------------------------------------------------
    def compile(self, node: ast.AST) -> tuple[_Fn, Callable, np.float64 | None]:
        """Return (closure over arrays, closure over floats, folded constant value or None)."""
        method = {
            ast.Constant: self._Constant,
            ast.Name: self._Name,
            ast.UnaryOp: self._UnaryOp,
            ast.BinOp: self._BinOp,
            ast.Call: self._Call,
        }.get(type(node))
        if method is None:
            raise self._refuse(node)
        return method(node)

    def _refuse(self, node: ast.AST) -> ExpressionError:
        if isinstance(node, ast.Attribute):
            col = _node_end(self.text, node) - len(node.attr)
            return self._fail(f"attribute access '.{node.attr}' is not allowed", column=col,
                              token="." + node.attr)
        if isinstance(node, ast.Subscript):
            seg = self._segment(node)
            return self._fail(f"subscript {seg!r} is not allowed", node, token=seg)
        if isinstance(node, ast.Compare):
            sym = _REFUSED_OPS.get(type(node.ops[0]), "?")
            col = self._op_column(node.left, node.comparators[0], sym.split()[0])
            return self._fail(f"comparison {sym!r} is not allowed", column=col, token=sym)
        if isinstance(node, ast.BoolOp):
            sym = _REFUSED_OPS[type(node.op)]
            col = self._op_column(node.values[0], node.values[1], sym)
            return self._fail(f"boolean operator {sym!r} is not allowed", column=col, token=sym)
        if isinstance(node, ast.IfExp):
            col = self._op_column(node.body, node.test, "if")
            return self._fail("conditional expression 'if ... else' is not allowed",
                              column=col, token="if")
        word = _NODE_WORDS.get(type(node), f"{type(node).__name__} syntax")
        seg = self._segment(node)
        return self._fail(f"{word} {seg!r} is not allowed", node, token=seg)

    def _Constant(self, node: ast.Constant):
        v = node.value
        if isinstance(v, str):
            return self._raise(f"string literal {v!r} is not allowed", node, token=repr(v))
        if isinstance(v, bool) or v is None or v is Ellipsis or not isinstance(v, (int, float)):
            seg = self._segment(node)
            return self._raise(f"literal {seg!r} is not allowed (numbers only)", node, token=seg)
        try:
            value = np.float64(v)
        except OverflowError:  # an int past float64's range (~1.8e308)
            value = np.float64(np.inf)
        if not np.isfinite(value):
            seg = self._segment(node)
            shown = seg if len(seg) <= 24 else f"{seg[:20]}... ({len(seg)} digits)"
            return self._raise(f"number {shown!r} is not finite (too large for a float)", node, token=seg)
        return self._const(value)

    @staticmethod
    def _const(value: np.float64):
        fv = float(value)
        return (lambda env: value), (lambda env: fv), value

    def _raise(self, what, node, **kw):
        raise self._fail(what, node, **kw)

    def _Name(self, node: ast.Name):
        name = node.id
        if name in self.variables:
            if name not in self.used:
                self.used.append(name)
            get = lambda env: env[name]  # noqa: E731
            return get, get, None
        if name in self.constants:
            return self._const(self.constants[name])
        if name in FUNCTIONS:
            raise self._fail(f"function {name!r} used without calling it", node, token=name)
        raise self._fail(f"unknown name {name!r}", node, token=name, hint=self._known_names())

    def _UnaryOp(self, node: ast.UnaryOp):
        if type(node.op) not in _UNARYOPS:
            sym = _REFUSED_OPS.get(type(node.op), "?")
            raise self._fail(f"operator {sym!r} is not allowed", node, token=sym)
        op, _ = _UNARYOPS[type(node.op)]
        fop = _FLOAT_OPS[type(node.op)]
        f, ff, c = self.compile(node.operand)
        if c is not None:
            return self._fold(node, op(c))
        return (lambda env: op(f(env))), (lambda env: fop(ff(env))), None

    def _BinOp(self, node: ast.BinOp):
        if type(node.op) not in _BINOPS:
            sym = _REFUSED_OPS.get(type(node.op), "?")
            col = self._op_column(node.left, node.right, sym)
            raise self._fail(f"operator {sym!r} is not allowed", column=col, token=sym)
        op, _ = _BINOPS[type(node.op)]
        fop = _FLOAT_OPS[type(node.op)]
        fa, ffa, ca = self.compile(node.left)
        fb, ffb, cb = self.compile(node.right)
        if ca is not None and cb is not None:
            with np.errstate(all="ignore"):
                return self._fold(node, op(ca, cb))
        return (lambda env: op(fa(env), fb(env))), (lambda env: fop(ffa(env), ffb(env))), None

    def _Call(self, node: ast.Call):
        if not isinstance(node.func, ast.Name):
            seg = self._segment(node.func)
            raise self._fail(f"call of {seg!r} is not allowed (only named functions)", node,
                             token=seg, hint="functions: " + ", ".join(FUNCTIONS))
        name = node.func.id
        if name not in FUNCTIONS:
            raise self._fail(f"call to unknown function {name!r}", node, token=name,
                             hint="allowed functions: " + ", ".join(FUNCTIONS))
        if node.keywords:
            kw = node.keywords[0]
            label = f"{kw.arg}=" if kw.arg is not None else "**"
            raise self._fail(f"keyword argument {label!r} in call to {name}() is not allowed",
                             kw, token=label)
        impl, lo, hi = FUNCTIONS[name]
        n = len(node.args)
        if any(isinstance(a, ast.Starred) for a in node.args):
            star = next(a for a in node.args if isinstance(a, ast.Starred))
            raise self._refuse(star)
        if n < lo or (hi is not None and n > hi):
            want = f"{lo}" if lo == hi else (f"at least {lo}" if hi is None else f"{lo}..{hi}")
            raise self._fail(f"{name}() takes {want} argument{'s' if want != '1' else ''}, "
                             f"got {n}", node, token=name)
        compiled = [self.compile(a) for a in node.args]
        fns = [f for f, _, _ in compiled]
        ffns = [ff for _, ff, _ in compiled]
        fimpl = _FLOAT_FUNCTIONS[name]
        if all(c is not None for _, _, c in compiled):
            with np.errstate(all="ignore"):
                return self._fold(node, impl(*[c for _, _, c in compiled]))
        if n == 1:
            (f,), (ff,) = fns, ffns
            return (lambda env: impl(f(env))), (lambda env: fimpl(ff(env))), None
        return (lambda env: impl(*[f(env) for f in fns])), (lambda env: fimpl(*[ff(env) for ff in ffns])), None

    def _fold(self, node: ast.AST, value) -> tuple[_Fn, Callable, np.float64]:
        value = np.float64(value)
        if not np.isfinite(value):
            seg = self._segment(node)
            raise self._fail(f"constant sub-expression {seg!r} is not finite ({value})", node,
                             token=seg)
        return self._const(value)
