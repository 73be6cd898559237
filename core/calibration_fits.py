"""Posture-map fits for calibration, from example (blend parameter → posture) pairs: a table's node
values by linear least squares (the interpolant is linear in them), a function's constants by least
squares (exact in one step when the expressions are linear in the constants, Gauss–Newton
otherwise), a learned map by `LearnedMap.fit`. Each fit reports its error at the examples and the
leave-one-out error (each example predicted by the fit to the others: how it interpolates).

Pure numpy; `toolpuppet calibrate posture` (app/calibrate.py) collects the examples and writes the
map; core/calibration.py holds the tracking calibrations (pivot, grip, IMU mount).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .expression import compile_expression
from .learned_map import LearnedMap
from .posture_map import FunctionMap, PostureMap, TableMap


@dataclass
class PostureFit:
    """A fitted posture map and how well it fits.

    rms / max_error: per output, at the examples; loo_rms: per output, leave-one-out over the
    examples inside the others' range (each predicted from the fit to the others: how the map
    interpolates; NaN when no example is inside). `table` holds the
    fitted nodes and values (table kind), `constants` the fitted constants (function kind), `model`
    the LearnedMap (learned kind); `notes` what was not fitted and why.
    """

    kind: str
    map: PostureMap
    rms: dict[str, float]
    max_error: dict[str, float]
    loo_rms: dict[str, float]
    table: dict | None = None
    constants: dict[str, float] | None = None
    model: LearnedMap | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def worst(self) -> float:
        return max(self.max_error.values()) if self.max_error else 0.0


def _as_xy(inputs, outputs, X, Y):
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if Y.ndim == 1:
        Y = Y[:, None]
    if X.shape != (len(X), len(inputs)) or Y.shape != (len(X), len(outputs)):
        raise ValueError(f"X {X.shape} / Y {Y.shape} do not match inputs {inputs} / outputs {outputs}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("examples must be finite numbers")
    return X, Y


def _predict(pm: PostureMap, inputs, outputs, X) -> np.ndarray:
    out = pm({n: X[:, i] for i, n in enumerate(inputs)})
    return np.stack([out[o] for o in outputs], axis=1)


def _errors(pm, inputs, outputs, X, Y):
    e = _predict(pm, inputs, outputs, X) - Y
    return ({o: float(np.sqrt(np.mean(e[:, j] ** 2))) for j, o in enumerate(outputs)},
            {o: float(np.max(np.abs(e[:, j]))) for j, o in enumerate(outputs)})


def _hat_basis(nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(M, n) weights of the clamped piecewise-linear interpolant: f(x) = B v."""
    xc = np.clip(x, nodes[0], nodes[-1])
    i = np.clip(np.searchsorted(nodes, xc, side="right") - 1, 0, len(nodes) - 2)
    t = (xc - nodes[i]) / (nodes[i + 1] - nodes[i])
    B = np.zeros((len(x), len(nodes)))
    B[np.arange(len(x)), i] = 1.0 - t
    B[np.arange(len(x)), i + 1] += t
    return B


def _second_diff(n: int) -> np.ndarray:
    D = np.zeros((max(n - 2, 0), n))
    for r in range(n - 2):
        D[r, r:r + 3] = [1.0, -2.0, 1.0]
    return D


def fit_table(inputs: Sequence[str], outputs: Sequence[str], X, Y, nodes=None, *,
              smoothing: float = 1e-9) -> tuple[TableMap, list[np.ndarray], dict[str, np.ndarray]]:
    """Table node values fitting the examples by least squares (the interpolant is linear in them).

    `nodes` None: 1-D, nodes at the examples' distinct inputs (so the table reproduces them exactly
    and interpolates linearly between); 2-D, the examples' grid when they form a full grid. Given
    nodes (a list per input) are kept. A small second-difference penalty (`smoothing`) fills nodes
    no example constrains with the smoothest values.
    """
    inputs, outputs = tuple(inputs), tuple(outputs)
    X, Y = _as_xy(inputs, outputs, X, Y)
    d = len(inputs)
    if d not in (1, 2):
        raise ValueError(f"a table has 1 or 2 inputs, not {d}")
    if nodes is None:
        axes = [np.unique(X[:, i]) for i in range(d)]
        if d == 2 and len(axes[0]) * len(axes[1]) != len(np.unique(X, axis=0)):
            raise ValueError("2-D examples that do not form a full grid need the table's nodes")
        if any(len(a) < 2 for a in axes):
            raise ValueError("need examples at two or more distinct values of each input")
    else:
        axes = [np.asarray(a, dtype=float) for a in (nodes if d == 2 else [np.ravel(nodes)])]
    if d == 1:
        B = _hat_basis(axes[0], X[:, 0])
        R = _second_diff(len(axes[0]))
        shape = (len(axes[0]),)
    else:
        bx, bz = _hat_basis(axes[0], X[:, 0]), _hat_basis(axes[1], X[:, 1])
        B = (bx[:, :, None] * bz[:, None, :]).reshape(len(X), -1)
        nx, nz = len(axes[0]), len(axes[1])
        R = np.vstack([np.kron(_second_diff(nx), np.eye(nz)), np.kron(np.eye(nx), _second_diff(nz))])
        shape = (nx, nz)
    lam = np.sqrt(smoothing) * max(1.0, np.linalg.norm(B))
    A = np.vstack([B, lam * R]) if len(R) else B
    rhs = np.vstack([Y, np.zeros((len(R), len(outputs)))]) if len(R) else Y
    V = np.linalg.lstsq(A, rhs, rcond=None)[0]
    values = {o: V[:, j].reshape(shape) for j, o in enumerate(outputs)}
    return TableMap(inputs, axes, values), axes, values


def _function_parts(inputs, expressions, constants):
    names = tuple(constants)
    compiled = {o: compile_expression(text, tuple(inputs) + names, {}) for o, text in expressions.items()}
    used = [n for n in names if any(n in e.names for e in compiled.values())]
    return compiled, used


def fit_function(inputs: Sequence[str], outputs: Sequence[str], expressions: Mapping[str, str],
                 constants: Mapping[str, float], X, Y, *, fit: Sequence[str] | None = None,
                 iterations: int = 50) -> tuple[dict[str, float], bool, list[str]]:
    """The expressions' constants fitted to the examples (least squares over all outputs at once).

    Returns (constants, linear, notes): every constant, fitted or not; whether the expressions were
    linear in the fitted constants (then the solution is exact in one step; otherwise it is
    refined by damped Gauss–Newton from the current values); notes on outputs with no constant
    (their expression cannot be tuned and is kept) and on constants the examples do not determine.
    """
    inputs, outputs = tuple(inputs), tuple(outputs)
    X, Y = _as_xy(inputs, outputs, X, Y)
    consts = {k: float(v) for k, v in constants.items()}
    compiled, used = _function_parts(inputs, {o: expressions[o] for o in outputs}, consts)
    names = [n for n in used if fit is None or n in fit]
    notes = [f"{o} = {expressions[o]!r} has no constant to fit; kept as written"
             for o in outputs if not any(n in compiled[o].names for n in names)]
    if not names:
        return consts, True, notes
    env_x = {n: X[:, i] for i, n in enumerate(inputs)}

    def residual(c):
        env = dict(env_x)
        env.update({k: v for k, v in consts.items()})
        env.update(dict(zip(names, c)))
        cols = [compiled[o].evaluate({k: v for k, v in env.items() if k in compiled[o].variables}) for o in outputs]
        return (np.stack(cols, axis=1) - Y).ravel()

    def jac(c):
        r0 = residual(c)
        J = np.empty((len(r0), len(c)))
        for j in range(len(c)):
            h = 1e-6 * max(1.0, abs(c[j]))
            cp = c.copy()
            cp[j] += h
            J[:, j] = (residual(cp) - r0) / h
        return r0, J

    c = np.array([consts[n] for n in names])
    r0, J = jac(c)
    probe = c + 0.37 * np.maximum(1.0, np.abs(c))
    r1, J1 = jac(probe)
    scale = max(1.0, float(np.abs(J).max()))
    linear = bool(np.allclose(J, J1, rtol=1e-4, atol=1e-6 * scale)
                  and np.allclose(r1, r0 + J @ (probe - c), rtol=1e-6, atol=1e-8 * scale * (1 + np.abs(probe - c).max())))
    sv = np.linalg.svd(J, compute_uv=False)
    if sv[-1] < 1e-9 * max(sv[0], 1e-300):
        notes.append(f"the examples do not determine all of {', '.join(names)} "
                     "(vary the inputs more); the smallest change was taken")
    if linear:
        c = c + np.linalg.lstsq(J, -r0, rcond=None)[0]
    else:
        mu = 1e-3
        cost = float(r0 @ r0)
        for _ in range(iterations):
            r0, J = jac(c)
            JtJ = J.T @ J
            step = np.linalg.solve(JtJ + mu * np.diag(np.diag(JtJ) + 1e-12), -J.T @ r0)
            trial = c + step
            r_try = residual(trial)
            if np.all(np.isfinite(r_try)) and r_try @ r_try < cost:
                c, cost, mu = trial, float(r_try @ r_try), mu * 0.3
                if np.linalg.norm(step) < 1e-12 * (1 + np.linalg.norm(c)):
                    break
            else:
                mu *= 10.0
                if mu > 1e8:
                    break
    consts.update(zip(names, (float(v) for v in c)))
    return consts, linear, notes


def fit_posture(kind: str, inputs: Sequence[str], outputs: Sequence[str], X, Y, *,
                nodes=None, expressions: Mapping[str, str] | None = None,
                constants: Mapping[str, float] | None = None, kernel: str = "thin_plate",
                smoothing: float = 0.0) -> PostureFit:
    """Fit a posture map of `kind` ('table' | 'function' | 'learned') to M examples X (M, d) →
    Y (M, k) and measure it (errors at the examples and leave-one-out)."""
    inputs, outputs = tuple(inputs), tuple(outputs)
    X, Y = _as_xy(inputs, outputs, X, Y)

    def fit(Xf, Yf, keep_nodes=None):
        if kind == "table":
            pm, axes, values = fit_table(inputs, outputs, Xf, Yf, keep_nodes)
            return pm, {"nodes": axes, "values": values}
        if kind == "function":
            if expressions is None:
                raise ValueError("a function fit needs the expressions")
            c, linear, notes = fit_function(inputs, outputs, expressions, constants or {}, Xf, Yf)
            return FunctionMap(inputs, {o: expressions[o] for o in outputs}, c), (c, linear, notes)
        if kind == "learned":
            return LearnedMap.fit(inputs, outputs, Xf, Yf, kernel=kernel, smoothing=smoothing), None
        raise ValueError(f"unknown posture map kind {kind!r} (table, function, learned)")

    pm, extra = fit(X, Y, nodes)
    rms, mx = _errors(pm, inputs, outputs, X, Y)
    loo = {o: float("nan") for o in outputs}
    if len(X) >= 3:
        errs = []
        for i in range(len(X)):
            keep = np.arange(len(X)) != i
            if np.any(X[i] < X[keep].min(axis=0)) or np.any(X[i] > X[keep].max(axis=0)):
                continue       # outside the others' range: that would test extrapolation
            try:
                # A table fitted to fewer examples keeps the full fit's nodes only when given.
                m_i, _ = fit(X[keep], Y[keep], nodes)
                errs.append(_predict(m_i, inputs, outputs, X[i:i + 1])[0] - Y[i])
            except (ValueError, np.linalg.LinAlgError):
                errs = []
                break
        if errs:
            e = np.array(errs).reshape(-1, len(outputs))
            loo = {o: float(np.sqrt(np.mean(e[:, j] ** 2))) for j, o in enumerate(outputs)}
    res = PostureFit(kind, pm, rms, mx, loo)
    if kind == "table":
        res.table = extra
    elif kind == "function":
        res.constants, linear, res.notes = extra
        if not linear:
            res.notes.append("the expressions are not linear in their constants: fitted by Gauss–Newton")
    else:
        res.model = pm
    return res
