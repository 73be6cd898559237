"""Posture maps: blend parameters → trunk posture parameters (MET step S104, claim 2).

A posture map takes the blend parameters of a frame batch (name → array of shape (N,), e.g. the
wrist-midpoint height ``Z`` for the drill, the distance ``L`` for the bat) and returns the trunk's
posture parameters (name → array (N,), e.g. ``bend`` and ``squat``). The text names three kinds:

* :class:`TableMap` — values authored at nodes; piecewise-linear interpolation in 1-D, bilinear on
  a grid in 2-D; exact at the nodes; inputs clamped to the node range (constant extrapolation).
* :class:`FunctionMap` — one restricted arithmetic expression per output
  (:mod:`toolpuppet.core.expression`), over the inputs and the profile's constants; the worked
  examples: twist = 2·atan(L); offset = (1/10)·(L/L0); side bend = k·X; squat = m·Z − n·X.
* :class:`LearnedMap` — a polyharmonic/RBF interpolant with an affine tail fitted with numpy to
  example (blend parameter → posture) pairs; inputs normalised to, and clamped to, the training box.

Every map is batched: the inputs broadcast together and every output has their broadcast shape, so
one call serves one frame (scalars) or N. Inputs not named by the map are ignored.

:func:`posture_map_from_config` builds a map from a tool profile's ``[posture]`` table.

I/O note: :meth:`LearnedMap.save`/:meth:`LearnedMap.load` (and the ``learned`` kind of the factory)
read and write one ``.npz`` file; everything else here is pure. The pure halves are
:meth:`LearnedMap.to_arrays`/:meth:`LearnedMap.from_arrays`.
"""

from __future__ import annotations

import abc
import math
import os
import zipfile
from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .errors import ConfigError, ExpressionError
from .expression import Expression, compile_expression

__all__ = [
    "PostureMap",
    "TableMap",
    "FunctionMap",
    "LearnedMap",
    "posture_map_from_config",
    "LEARNED_FORMAT_VERSION",
]

LEARNED_FORMAT_VERSION = 1
"""Version of the ``.npz`` layout written by :meth:`LearnedMap.save`."""


# ----------------------------------------------------------------------------------------------
# common interface


class PostureMap(abc.ABC):
    """Blend parameters → posture parameters.

    ``inputs``: the blend-parameter names it reads; ``outputs``: the posture-parameter names it
    returns. ``map(params)`` returns ``{output: float ndarray}`` with the broadcast shape of the
    inputs; a missing input raises KeyError, extra entries of `params` are ignored.
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def __call__(self, params: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        missing = [n for n in self.inputs if n not in params]
        if missing:
            raise KeyError(
                f"{type(self).__name__} needs blend parameter {missing[0]!r} "
                f"(inputs: {', '.join(self.inputs)}; got: {', '.join(map(str, params)) or 'none'})"
            )
        arrays = np.broadcast_arrays(*(np.asarray(params[n], dtype=float) for n in self.inputs))
        return self._evaluate(arrays)

    def call_floats(self, params: Mapping[str, float]) -> dict[str, float]:
        """One frame on Python floats: like calling the map, with floats in and out (the live
        path, where the arrays' per-call overhead would dominate)."""
        return self._evaluate_floats([params[n] for n in self.inputs])

    def _evaluate_floats(self, x: list[float]) -> dict[str, float]:
        """Outputs as floats for float inputs (one frame); subclasses may skip the arrays."""
        return {k: float(np.ravel(v)[0]) for k, v in self._evaluate([np.array([v]) for v in x]).items()}

    @abc.abstractmethod
    def _evaluate(self, x: list[np.ndarray]) -> dict[str, np.ndarray]:
        """Outputs from the inputs, already float and broadcast to one shape, in `inputs` order."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(inputs={self.inputs!r}, outputs={self.outputs!r})"


def _names(names: Iterable[str], what: str) -> tuple[str, ...]:
    if isinstance(names, str):
        raise ValueError(f"{what} must be a list of names, not the string {names!r}")
    out = tuple(names)
    for n in out:
        if not isinstance(n, str) or not n.isidentifier():
            raise ValueError(f"{what}: {n!r} is not a valid name")
    if len(set(out)) != len(out):
        dup = next(n for n in out if out.count(n) > 1)
        raise ValueError(f"{what}: {dup!r} is listed twice")
    if not out:
        raise ValueError(f"{what}: at least one name is needed")
    return out


# ----------------------------------------------------------------------------------------------
# table


def _check_nodes(nodes) -> np.ndarray:
    """A strictly increasing, finite 1-D node array of length ≥ 2 (ValueError otherwise)."""
    a = np.asarray(nodes, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"must be a 1-D list of numbers, got shape {a.shape}")
    if a.size < 2:
        raise ValueError(f"needs at least 2 nodes, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError("must be finite numbers")
    d = np.diff(a)
    if not np.all(d > 0):
        i = int(np.argmax(~(d > 0)))
        raise ValueError(
            f"must be strictly increasing (node {i + 1} = {a[i + 1]!r} after {a[i]!r})"
        )
    return a


def _locate(nodes: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell index i ∈ [0, n−2] and fraction t ∈ [0, 1] with x clamped to [nodes[0], nodes[-1]].

    x = nodes[j] gives t = 0 (j < n−1) or t = 1 (j = n−1), so the lerp (1−t)·v_i + t·v_{i+1}
    returns the node value exactly. NaN propagates to t.
    """
    xc = np.clip(x, nodes[0], nodes[-1])
    i = np.clip(np.searchsorted(nodes, xc, side="right") - 1, 0, nodes.size - 2)
    lo = nodes[i]
    t = (xc - lo) / (nodes[i + 1] - lo)
    return i, t


class TableMap(PostureMap):
    """Values authored at nodes, interpolated (bi)linearly, clamped outside the node range.

    1-D: ``TableMap(["Z"], [z_nodes], {"bend": b, "squat": s})``, b and s of shape (n,);
    ``nodes`` may also be given flat (``z_nodes``) when there is one input.
    2-D: ``TableMap(["X", "Z"], [x_nodes, z_nodes], {"squat": grid})``, grid of shape (nx, nz)
    with ``grid[i, j]`` the value at (x_nodes[i], z_nodes[j]).

    f(x) = (1−t)·v_i + t·v_{i+1}, t = (x − x_i)/(x_{i+1} − x_i); bilinear: the tensor product.
    Nodes must be finite and strictly increasing (ValueError naming the axis otherwise).
    """

    def __init__(self, inputs: Sequence[str], nodes, values: Mapping[str, object]) -> None:
        self.inputs = _names(inputs, "inputs")
        if len(self.inputs) not in (1, 2):
            raise ValueError(f"a table has 1 or 2 inputs, got {len(self.inputs)}")
        if len(self.inputs) == 1 and np.ndim(nodes) == 1:
            nodes = [nodes]
        if len(nodes) != len(self.inputs):
            raise ValueError(f"nodes: need one node list per input ({len(self.inputs)}), "
                             f"got {len(nodes)}")
        axes = []
        for name, n in zip(self.inputs, nodes):
            try:
                axes.append(_check_nodes(n))
            except ValueError as e:
                raise ValueError(f"nodes of {name!r}: {e}") from None
        self.nodes: tuple[np.ndarray, ...] = tuple(axes)
        shape = tuple(a.size for a in axes)
        self.outputs = _names(values.keys(), "outputs")
        self.values: dict[str, np.ndarray] = {}
        for name, v in values.items():
            a = np.asarray(v, dtype=float)
            if a.shape != shape:
                raise ValueError(f"values of {name!r}: shape {a.shape} does not match the nodes "
                                 f"{shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"values of {name!r}: must be finite numbers")
            a.setflags(write=False)
            self.values[name] = a
        for a in self.nodes:
            a.setflags(write=False)
        self._node_lists = [a.tolist() for a in self.nodes]
        self._value_lists = {k: v.tolist() for k, v in self.values.items()}

    def _evaluate_floats(self, x):
        """`_evaluate` on floats: the cell by bisection, the same lerp."""
        cells = []
        for nodes, v in zip(self._node_lists, x):
            lo, hi = nodes[0], nodes[-1]
            xc = lo if v < lo else (hi if v > hi else v)
            i = min(max(bisect_right(nodes, xc) - 1, 0), len(nodes) - 2)
            cells.append((i, (xc - nodes[i]) / (nodes[i + 1] - nodes[i])))
        if len(cells) == 1:
            (i, t), = cells
            s = 1.0 - t
            return {k: s * v[i] + t * v[i + 1] for k, v in self._value_lists.items()}
        (i, tx), (j, ty) = cells
        sx, sy = 1.0 - tx, 1.0 - ty
        return {
            k: sy * (sx * v[i][j] + tx * v[i + 1][j]) + ty * (sx * v[i][j + 1] + tx * v[i + 1][j + 1])
            for k, v in self._value_lists.items()
        }

    def _evaluate(self, x):
        if len(self.nodes) == 1:
            i, t = _locate(self.nodes[0], x[0])
            s = 1.0 - t
            return {k: s * v[i] + t * v[i + 1] for k, v in self.values.items()}
        (i, tx), (j, ty) = _locate(self.nodes[0], x[0]), _locate(self.nodes[1], x[1])
        sx, sy = 1.0 - tx, 1.0 - ty
        return {
            k: sy * (sx * v[i, j] + tx * v[i + 1, j]) + ty * (sx * v[i, j + 1] + tx * v[i + 1, j + 1])
            for k, v in self.values.items()
        }


# ----------------------------------------------------------------------------------------------
# function


class FunctionMap(PostureMap):
    """One restricted arithmetic expression per output over the inputs and named constants.

    ``FunctionMap(["L"], {"twist": "2*atan(L)", "offset": "(1/10)*(L/L0)"}, {"L0": 0.8})``.
    Expressions are compiled once (ExpressionError on anything outside the grammar); an
    already compiled :class:`Expression` over exactly `inputs` is taken as is.
    """

    def __init__(self, inputs: Sequence[str], expressions: Mapping[str, str | Expression],
                 constants: Mapping[str, float] | None = None) -> None:
        self.inputs = _names(inputs, "inputs")
        self.outputs = _names(expressions.keys(), "outputs")
        self.constants = dict(constants or {})
        self.expressions: dict[str, Expression] = {}
        for out, e in expressions.items():
            if isinstance(e, Expression):  # already compiled (its constants are baked in)
                if e.variables != self.inputs:
                    raise ValueError(f"expression for {out!r} was compiled over {e.variables}, "
                                     f"not the inputs {self.inputs}")
            else:
                e = compile_expression(e, self.inputs, self.constants)
            self.expressions[out] = e

    def _evaluate(self, x):
        env = dict(zip(self.inputs, x))
        return {k: e.evaluate(env) for k, e in self.expressions.items()}

    def _evaluate_floats(self, x):
        env = dict(zip(self.inputs, x))
        return {k: e.evaluate_float(env) for k, e in self.expressions.items()}


# ----------------------------------------------------------------------------------------------
# learned


def _kernel(name: str, r: np.ndarray, epsilon: float) -> np.ndarray:
    """Radial basis φ(r): thin_plate r²·log r, cubic r³, linear r, gaussian exp(−(ε r)²)."""
    if name == "thin_plate":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(r > 0.0, r * r * np.log(np.where(r > 0.0, r, 1.0)), 0.0)
    if name == "cubic":
        return r * r * r
    if name == "linear":
        return r
    if name == "gaussian":
        return np.exp(-((epsilon * r) ** 2))
    raise ValueError(f"unknown kernel {name!r} (one of {', '.join(LearnedMap.KERNELS)})")


# `_kernel` of one radius on floats (the learned map's one-frame path)
_FLOAT_KERNELS = {
    "thin_plate": lambda r, eps: r * r * math.log(r) if r > 0.0 else 0.0,
    "cubic": lambda r, eps: r * r * r,
    "linear": lambda r, eps: r,
    "gaussian": lambda r, eps: math.exp(-((eps * r) ** 2)),
}


def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1))


class LearnedMap(PostureMap):
    """A radial-basis interpolant with an affine tail, fitted to example pairs.

    Inputs are normalised to the training box, u = (x − lo)/(hi − lo) ∈ [0, 1]^d (a constant
    input dimension gets scale 1), and clamped to it at prediction, so the map never extrapolates
    beyond what it was shown along any axis. Then

        y(u) = Σ_i w_i φ(‖u − c_i‖) + a_0 + Σ_j a_j u_j,

    with (w, a) solving [[Φ + λI, P], [Pᵀ, 0]] [w; a] = [Y; 0] (least squares, so duplicate or
    degenerate samples do not break the fit). The default thin-plate kernel with λ ≈ 0 interpolates
    the samples and is the smoothest (minimum bending energy) such interpolant; λ > 0 smooths noisy
    examples. Works from a handful of samples to a few hundred (the solve is O(M³)).
    """

    KERNELS = ("thin_plate", "cubic", "linear", "gaussian")

    def __init__(self, inputs, outputs, *, centres, weights, poly, lo, hi,
                 kernel="thin_plate", epsilon=1.0, smoothing=0.0) -> None:
        self.inputs = _names(inputs, "inputs")
        self.outputs = _names(outputs, "outputs")
        d, k = len(self.inputs), len(self.outputs)
        self.centres = np.asarray(centres, dtype=float)
        self.weights = np.asarray(weights, dtype=float)
        self.poly = np.asarray(poly, dtype=float)
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        if kernel not in self.KERNELS:
            raise ValueError(f"kernel: unknown kernel {kernel!r} (one of "
                             f"{', '.join(self.KERNELS)})")
        self.kernel = str(kernel)
        self.epsilon = float(epsilon)
        self.smoothing = float(smoothing)
        m = self.centres.shape[0] if self.centres.ndim == 2 else -1
        expect = {"centres": (m, d), "weights": (m, k), "poly": (d + 1, k), "lo": (d,), "hi": (d,)}
        for key, shape in expect.items():
            got = getattr(self, key).shape
            if m < 1 or got != shape:
                raise ValueError(f"{key}: shape {got}, expected {shape}")
            if not np.all(np.isfinite(getattr(self, key))):
                raise ValueError(f"{key}: must be finite")
        if np.any(self.hi < self.lo):
            raise ValueError("hi: below lo")
        if not (np.isfinite(self.epsilon) and self.epsilon > 0):
            raise ValueError("epsilon: must be a positive number")
        span = self.hi - self.lo
        self._scale = np.where(span > 0.0, span, 1.0)
        self._floats: tuple | None = None

    # -- fitting -------------------------------------------------------------------------------
    @classmethod
    def fit(cls, inputs: Sequence[str], outputs: Sequence[str], X, Y, *,
            kernel: str = "thin_plate", smoothing: float = 0.0, epsilon: float = 1.0) -> "LearnedMap":
        """Fit to M examples: X (M, d) blend parameters, Y (M, k) posture parameters.

        1-D X is taken as (M, 1) when d = 1, 1-D Y as (M, 1) when k = 1. `smoothing` λ ≥ 0 is the
        ridge added to the kernel matrix (in normalised units; 0 interpolates); `epsilon` is the
        gaussian kernel's shape (in normalised units; unused by the others).
        """
        inputs, outputs = _names(inputs, "inputs"), _names(outputs, "outputs")
        d, k = len(inputs), len(outputs)
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if X.ndim == 1 and d == 1:
            X = X[:, None]
        if Y.ndim == 1 and k == 1:
            Y = Y[:, None]
        if X.ndim != 2 or X.shape[1] != d:
            raise ValueError(f"X: shape {X.shape}, expected (M, {d}) for inputs {inputs}")
        if Y.ndim != 2 or Y.shape[1] != k:
            raise ValueError(f"Y: shape {Y.shape}, expected (M, {k}) for outputs {outputs}")
        if X.shape[0] != Y.shape[0]:
            raise ValueError(f"X has {X.shape[0]} samples, Y has {Y.shape[0]}")
        if X.shape[0] < 1:
            raise ValueError("need at least one example")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            raise ValueError("X and Y must be finite")
        if not (np.isfinite(smoothing) and smoothing >= 0):
            raise ValueError("smoothing must be ≥ 0")
        lo, hi = X.min(axis=0), X.max(axis=0)
        span = hi - lo
        U = (X - lo) / np.where(span > 0.0, span, 1.0)
        m = U.shape[0]
        if kernel not in cls.KERNELS:
            raise ValueError(f"kernel: unknown kernel {kernel!r} (one of "
                             f"{', '.join(cls.KERNELS)})")
        phi = _kernel(kernel, _pairwise(U, U), float(epsilon)) + smoothing * np.eye(m)
        P = np.hstack([np.ones((m, 1)), U])
        A = np.block([[phi, P], [P.T, np.zeros((d + 1, d + 1))]])
        rhs = np.vstack([Y, np.zeros((d + 1, k))])
        sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
        return cls(inputs, outputs, centres=U, weights=sol[:m], poly=sol[m:], lo=lo, hi=hi,
                   kernel=kernel, epsilon=epsilon, smoothing=smoothing)

    # -- evaluation ----------------------------------------------------------------------------
    def predict(self, X) -> np.ndarray:
        """Posture parameters (N, k) for blend parameters X (N, d), inputs clamped to the box."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        U = np.clip((X - self.lo) / self._scale, 0.0, 1.0)
        U = np.where(np.isnan(X), np.nan, U)
        phi = _kernel(self.kernel, _pairwise(U, self.centres), self.epsilon)
        return phi @ self.weights + self.poly[0] + U @ self.poly[1:]

    def _evaluate(self, x):
        shape = x[0].shape
        X = np.stack([a.reshape(-1) for a in x], axis=-1)
        Y = self.predict(X)
        return {name: Y[:, j].reshape(shape) for j, name in enumerate(self.outputs)}

    def _evaluate_floats(self, x: list[float]) -> dict[str, float]:
        """`predict` of one frame on Python floats (the same sums, to rounding)."""
        fl = self._floats
        if fl is None:
            fl = self._floats = (self.lo.tolist(), self._scale.tolist(), self.centres.tolist(),
                                 self.weights.tolist(), self.poly.tolist(), _FLOAT_KERNELS[self.kernel])
        lo, scale, centres, weights, poly, kernel = fl
        u = []
        for v, a, s in zip(x, lo, scale):
            w = (v - a) / s
            u.append(w if w != w else (0.0 if w < 0.0 else (1.0 if w > 1.0 else w)))  # NaN stays NaN
        y = list(poly[0])
        eps = self.epsilon
        for c, wrow in zip(centres, weights):
            s = 0.0
            for a, b in zip(u, c):
                s += (a - b) * (a - b)
            phi = kernel(math.sqrt(s), eps)
            for k, wk in enumerate(wrow):
                y[k] += phi * wk
        for uj, prow in zip(u, poly[1:]):
            for k, pk in enumerate(prow):
                y[k] += uj * pk
        return dict(zip(self.outputs, y))

    # -- persistence ---------------------------------------------------------------------------
    _KEYS = ("format_version", "kind", "kernel", "inputs", "outputs", "centres", "weights",
             "poly", "lo", "hi", "epsilon", "smoothing")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The model as plain arrays (strings as unicode arrays: no pickle needed)."""
        return {
            "format_version": np.array(LEARNED_FORMAT_VERSION),
            "kind": np.array("rbf"),
            "kernel": np.array(self.kernel),
            "inputs": np.array(self.inputs),
            "outputs": np.array(self.outputs),
            "centres": self.centres,
            "weights": self.weights,
            "poly": self.poly,
            "lo": self.lo,
            "hi": self.hi,
            "epsilon": np.array(self.epsilon),
            "smoothing": np.array(self.smoothing),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], *, source: str = "<arrays>") -> "LearnedMap":
        """Rebuild from :meth:`to_arrays`; ConfigError(file=source, key=bad key) on any problem."""

        def get(key):
            if key not in arrays:
                raise ConfigError(key, "missing", file=source)
            try:
                return np.asarray(arrays[key])
            except Exception as e:  # a damaged archive member fails when read
                raise ConfigError(key, f"cannot be read ({type(e).__name__}: {e})",
                                  file=source) from e

        def scalar(key, kind):
            a = get(key)
            if a.shape != () or a.dtype.kind not in kind:
                raise ConfigError(key, f"expected a scalar of kind {kind!r}, got {a.dtype} "
                                  f"{a.shape}", file=source)
            return a.item()

        version = scalar("format_version", "iu")
        if version != LEARNED_FORMAT_VERSION:
            raise ConfigError("format_version", f"is {version}, this toolpuppet reads version "
                              f"{LEARNED_FORMAT_VERSION}", file=source)
        if scalar("kind", "U") != "rbf":
            raise ConfigError("kind", f"is {scalar('kind', 'U')!r}, expected 'rbf'", file=source)
        names = {}
        for key in ("inputs", "outputs"):
            a = get(key)
            if a.ndim != 1 or a.dtype.kind != "U":
                raise ConfigError(key, f"expected a 1-D list of names, got {a.dtype} {a.shape}",
                                  file=source)
            names[key] = [str(s) for s in a]
        fields = {}
        for key in ("centres", "weights", "poly", "lo", "hi"):
            a = get(key)
            if a.dtype.kind not in "fiu":
                raise ConfigError(key, f"expected numbers, got {a.dtype}", file=source)
            fields[key] = a
        kernel = scalar("kernel", "U")
        epsilon = scalar("epsilon", "fiu")
        smoothing = scalar("smoothing", "fiu")
        try:
            return cls(names["inputs"], names["outputs"], kernel=kernel, epsilon=epsilon,
                       smoothing=smoothing, **fields)
        except ValueError as e:
            key, _, reason = str(e).partition(": ")
            if key not in cls._KEYS:
                key, reason = None, str(e)
            raise ConfigError(key, reason, file=source) from e

    def save(self, path: str | os.PathLike) -> None:
        """Write the model to `path` as an uncompressed .npz (the name is used as given)."""
        with open(path, "wb") as f:
            np.savez(f, **self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LearnedMap":
        """Read a model written by :meth:`save`; ConfigError naming the file (and key) otherwise."""
        source = os.fspath(path)
        try:
            with np.load(source, allow_pickle=False) as data:
                if not isinstance(data, np.lib.npyio.NpzFile):
                    raise ConfigError(None, "not an .npz archive (a single .npy array?)",
                                      file=source)
                arrays = {}
                for key in data.files:
                    try:
                        arrays[key] = data[key]
                    except Exception as e:
                        raise ConfigError(key, f"cannot be read ({type(e).__name__}: {e})",
                                          file=source) from e
        except ConfigError:
            raise
        except FileNotFoundError as e:
            raise ConfigError(None, "file not found", file=source) from e
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
            raise ConfigError(None, f"not a readable .npz model ({type(e).__name__}: {e})",
                              file=source) from e
        return cls.from_arrays(arrays, source=source)


# ----------------------------------------------------------------------------------------------
# configuration


_POSTURE_KEYS = {"kind", "inputs", "outputs", "table", "function", "learned"}


def posture_map_from_config(
    cfg: Mapping,
    *,
    base_dir: str | os.PathLike | None = None,
    constants: Mapping[str, float] | None = None,
    file: str | None = None,
    prefix: str = "posture",
) -> PostureMap:
    """Build the map described by a profile's ``[posture]`` table.

    ``cfg`` holds ``kind`` ("table" | "function" | "learned"), ``inputs`` (blend-parameter
    names), optionally ``outputs`` (checked against what the kind defines), and the sub-table of
    that kind:

    * ``table``: ``nodes`` (a list for one input, ``[[x...], [y...]]`` for two) and one list (1-D)
      or grid (2-D, rows along the first input) per output;
    * ``function``: one expression string per output, over the inputs and `constants`;
    * ``learned``: ``model``, a .npz path relative to `base_dir` (or absolute).

    Sub-tables of the kinds not selected are ignored. Errors raise ``ConfigError(key, reason)``
    with the key path under `prefix` (e.g. ``posture.table.nodes``) and `file` when given.
    """
    def err(key: str, reason: str) -> ConfigError:
        return ConfigError(f"{prefix}.{key}" if key else prefix, reason, file=file)

    if not isinstance(cfg, Mapping):
        raise err("", f"must be a table, got {type(cfg).__name__}")
    unknown = sorted(set(cfg) - _POSTURE_KEYS)
    if unknown:
        raise err(unknown[0], f"unknown key (expected: {', '.join(sorted(_POSTURE_KEYS))})")
    kind = cfg.get("kind")
    if kind is None:
        raise err("kind", "missing (one of 'table', 'function', 'learned')")
    if kind not in ("table", "function", "learned"):
        raise err("kind", f"{kind!r} is not one of 'table', 'function', 'learned'")
    if "inputs" not in cfg:
        raise err("inputs", "missing (a list of blend-parameter names)")
    try:
        inputs = _names(_list(cfg["inputs"]), "inputs")
    except (ValueError, TypeError) as e:
        raise err("inputs", str(e).removeprefix("inputs: ")) from None
    section = cfg.get(kind)
    if section is None:
        raise err(kind, f"missing (kind = {kind!r} needs a [{prefix}.{kind}] table)")
    if not isinstance(section, Mapping):
        raise err(kind, f"must be a table, got {type(section).__name__}")

    if kind == "table":
        pm = _table_from_config(section, inputs, err)
    elif kind == "function":
        pm = _function_from_config(section, inputs, constants, err)
    else:
        pm = _learned_from_config(section, inputs, base_dir, err)

    if "outputs" in cfg:
        try:
            declared = _names(_list(cfg["outputs"]), "outputs")
        except (ValueError, TypeError) as e:
            raise err("outputs", str(e).removeprefix("outputs: ")) from None
        if set(declared) != set(pm.outputs):
            raise err("outputs", f"lists {', '.join(declared)} but the {kind} defines "
                      f"{', '.join(pm.outputs)}")
    return pm


def _list(v):
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
        raise TypeError(f"must be a list, got {type(v).__name__}")
    return list(v)


def _numbers(v, ndim: int) -> np.ndarray:
    """A float array of `ndim` dimensions from nested lists of int/float (no bools, no strings)."""
    def check(x, depth):
        if depth == ndim:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ValueError(f"expected a number, got {x!r}")
            return
        if isinstance(x, (str, bytes)) or not isinstance(x, Sequence):
            raise ValueError(f"expected a {'list' if depth + 1 == ndim else 'list of lists'}, "
                             f"got {x!r}")
        for item in x:
            check(item, depth + 1)

    check(v, 0)
    try:
        a = np.asarray(v, dtype=float)
    except ValueError:
        raise ValueError("rows must all have the same length") from None
    if a.ndim != ndim:
        raise ValueError("rows must all have the same length")
    return a


def _table_from_config(section, inputs, err) -> TableMap:
    if len(inputs) not in (1, 2):
        raise err("inputs", f"a table takes 1 or 2 inputs, got {len(inputs)}")
    d = len(inputs)
    if "nodes" not in section:
        raise err("table.nodes", "missing")
    raw = section["nodes"]
    if d == 1:
        try:
            node_list = [_check_nodes(_numbers(raw, 1))]
        except ValueError as e:
            raise err("table.nodes", str(e)) from None
    else:
        if isinstance(raw, (str, bytes)) or not isinstance(raw, Sequence) or len(raw) != 2:
            raise err("table.nodes", f"a 2-D table needs nodes = [[...{inputs[0]}...], "
                      f"[...{inputs[1]}...]]")
        node_list = []
        for axis, (name, r) in enumerate(zip(inputs, raw)):
            try:
                node_list.append(_check_nodes(_numbers(r, 1)))
            except ValueError as e:
                raise err(f"table.nodes[{axis}]", f"{e} (nodes of {name})") from None
    shape = tuple(a.size for a in node_list)
    values = {}
    for name, v in section.items():
        if name == "nodes":
            continue
        try:
            a = _numbers(v, d)
        except ValueError as e:
            raise err(f"table.{name}", str(e)) from None
        if a.shape != shape:
            want = f"{shape[0]} values" if d == 1 else f"a {shape[0]}x{shape[1]} grid"
            raise err(f"table.{name}", f"has shape {a.shape}, the nodes need {want}")
        if not np.all(np.isfinite(a)):
            raise err(f"table.{name}", "must be finite numbers")
        if not name.isidentifier():
            raise err(f"table.{name}", "is not a valid posture-parameter name")
        values[name] = a
    if not values:
        raise err("table", "defines no output (add one list of values per posture parameter)")
    return TableMap(inputs, node_list, values)


def _function_from_config(section, inputs, constants, err) -> FunctionMap:
    if not section:
        raise err("function", "defines no output (add name = \"expression\" per posture "
                  "parameter)")
    for name, text in section.items():
        if not isinstance(text, str):
            raise err(f"function.{name}", f"must be an expression string, got {text!r}")
        if not name.isidentifier():
            raise err(f"function.{name}", "is not a valid posture-parameter name")
    consts = dict(constants or {})
    compiled = {}
    for name, text in section.items():
        try:
            compiled[name] = compile_expression(text, inputs, consts)
        except ExpressionError as e:
            raise err(f"function.{name}", str(e)) from e
    return FunctionMap(inputs, compiled, consts)


def _learned_from_config(section, inputs, base_dir, err) -> LearnedMap:
    unknown = sorted(set(section) - {"model"})
    if unknown:
        raise err(f"learned.{unknown[0]}", "unknown key (expected: model)")
    model = section.get("model")
    if model is None:
        raise err("learned.model", "missing (path of the .npz model, relative to the profile)")
    if not isinstance(model, str) or not model:
        raise err("learned.model", f"must be a file path string, got {model!r}")
    path = model if base_dir is None or os.path.isabs(model) else os.path.join(base_dir, model)
    try:
        pm = LearnedMap.load(path)
    except ConfigError as e:
        raise err("learned.model", f"cannot load {e}") from e
    if tuple(pm.inputs) != tuple(inputs):
        raise err("inputs", f"are {', '.join(inputs)} but the model {model} was fitted on "
                  f"{', '.join(pm.inputs)}")
    return pm
