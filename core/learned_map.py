"""The learned posture map: blend parameters → posture parameters by a radial-basis interpolant
with an affine tail, fitted with numpy to example pairs (core.posture_map's third kind).

I/O note: `LearnedMap.save`/`LearnedMap.load` write and read one ``.npz`` file; the pure halves are
`LearnedMap.to_arrays`/`LearnedMap.from_arrays` and `read_npz` (an archive's bytes, checked).
"""

from __future__ import annotations

import io
import math
import os
import zipfile
from collections.abc import Mapping, Sequence

import numpy as np

from .errors import ConfigError
from .input_files import format_size, read_input_file
from .posture_map import PostureMap, _names

__all__ = ["LearnedMap", "LEARNED_FORMAT_VERSION", "MAX_MODEL_BYTES", "read_npz"]

LEARNED_FORMAT_VERSION = 1
"""Version of the ``.npz`` layout written by :meth:`LearnedMap.save`."""

def _kernel(name: str, s: np.ndarray, epsilon: float) -> np.ndarray:
    """Radial basis φ of the squared distances s = r²: thin_plate r²·log r = s·log s / 2, cubic r³,
    linear r, gaussian exp(−(ε r)²) (no square root taken where the kernel needs none)."""
    if name == "thin_plate":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(s > 0.0, 0.5 * s * np.log(np.where(s > 0.0, s, 1.0)), 0.0)
    if name == "cubic":
        return s * np.sqrt(s)
    if name == "linear":
        return np.sqrt(s)
    if name == "gaussian":
        return np.exp(-epsilon * epsilon * s)
    raise ValueError(f"unknown kernel {name!r} (one of {', '.join(LearnedMap.KERNELS)})")


# `_kernel` on floats (the learned map's one-frame path)
_FLOAT_KERNELS = {
    "thin_plate": lambda ss, eps: [0.5 * s * math.log(s) if s > 0.0 else 0.0 for s in ss],
    "cubic": lambda ss, eps: [s * math.sqrt(s) for s in ss],
    "linear": lambda ss, eps: [math.sqrt(s) for s in ss],
    "gaussian": lambda ss, eps: [math.exp(-eps * eps * s) for s in ss],
}


def _squared_distances(centres: np.ndarray, u: np.ndarray) -> np.ndarray:
    """‖u_n − c_m‖² (M, N) of points u (N, d) to centres (M, d), one input at a time."""
    s = np.square(centres[:, :1] - u[:, 0])
    for j in range(1, u.shape[1]):
        s += np.square(centres[:, j:j + 1] - u[:, j])
    return s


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
        self._stacked = np.vstack([self.weights, self.poly[1:], self.poly[:1]])   # the terms' weights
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
        phi = _kernel(kernel, _squared_distances(U, U), float(epsilon)) + smoothing * np.eye(m)
        P = np.hstack([np.ones((m, 1)), U])
        A = np.block([[phi, P], [P.T, np.zeros((d + 1, d + 1))]])
        rhs = np.vstack([Y, np.zeros((d + 1, k))])
        sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
        return cls(inputs, outputs, centres=U, weights=sol[:m], poly=sol[m:], lo=lo, hi=hi,
                   kernel=kernel, epsilon=epsilon, smoothing=smoothing)

    # -- evaluation ----------------------------------------------------------------------------
    def predict(self, X) -> np.ndarray:
        """Posture parameters (N, k) for blend parameters X (N, d), inputs clamped to the box.

        Every frame's terms [φ(‖u − c_i‖); u; 1] (M + d + 1, N) weighted by the stacked weights
        [w; a_1..a_d; a_0], one output at a time: a sum over the terms' rows, on one thread (a
        matrix product here would go to a BLAS that runs it multi-threaded, which on a shared
        machine doubles the CPU time of a batch and gains nothing)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        U = np.clip((X - self.lo) / self._scale, 0.0, 1.0)
        U = np.where(np.isnan(X), np.nan, U)
        m, d = self.centres.shape
        terms = np.empty((m + d + 1, U.shape[0]))
        terms[:m] = _kernel(self.kernel, _squared_distances(self.centres, U), self.epsilon)
        terms[m:m + d] = U.T
        terms[-1] = 1.0
        return np.stack([np.einsum("mn,m->n", terms, w) for w in self._stacked.T], axis=-1)

    def _evaluate(self, x):
        shape = x[0].shape
        X = np.stack([a.reshape(-1) for a in x], axis=-1)
        Y = self.predict(X)
        return {name: Y[:, j].reshape(shape) for j, name in enumerate(self.outputs)}

    def _evaluate_floats(self, x: list[float]) -> dict[str, float]:
        """`predict` of one frame: the kernel values on Python floats, then one product with the
        weights and the affine tail stacked, [w; a_1..a_d; a_0] (the same sums, to rounding)."""
        fl = self._floats
        if fl is None:
            fl = self._floats = (self.lo.tolist(), self._scale.tolist(), self.centres.T.tolist(),
                                 _FLOAT_KERNELS[self.kernel])
        lo, scale, columns, kernel = fl
        u = []
        for v, a, s in zip(x, lo, scale):
            w = (v - a) / s
            u.append(w if w != w else (0.0 if w < 0.0 else (1.0 if w > 1.0 else w)))  # NaN stays NaN
        ss = None
        for uj, col in zip(u, columns):      # squared distances to the centres, one input at a time
            ss = ([(uj - c) * (uj - c) for c in col] if ss is None
                  else [s + (uj - c) * (uj - c) for s, c in zip(ss, col)])
        terms = kernel(ss, self.epsilon)
        terms += u
        terms.append(1.0)
        return dict(zip(self.outputs, np.dot(terms, self._stacked).tolist()))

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
        """Read a model written by :meth:`save`; ConfigError naming the file (and key) otherwise.

        The file is read through `read_input_file` (a FIFO, a device or a directory refused at
        once, at most `MAX_MODEL_BYTES`), and its archive checked by `read_npz` before any array
        is decompressed, so a zip bomb is refused in milliseconds.
        """
        source = os.fspath(path)
        data = read_input_file(source, limit=MAX_MODEL_BYTES, what="learned model (.npz)")
        return cls.from_arrays(read_npz(data, source=source), source=source)


MAX_MODEL_BYTES = 16 * 2**20
"""The largest model file read, and the most its arrays may take unpacked (a fitted map of a few
hundred examples takes a few KiB)."""
_MAX_MEMBERS = 64


def read_npz(data: bytes, *, source: str, limit: int = MAX_MODEL_BYTES) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` archive held in `data`, checked before they are unpacked.

    Each member must be a ``.npy`` whose declared size (the zip's) and header (shape × item size)
    agree and whose sizes sum to at most `limit`; pickled objects are refused. ConfigError names
    `source` and the member otherwise.
    """
    if data.startswith(b"\x93NUMPY"):
        raise ConfigError(None, "is a single .npy array, not an .npz archive of a learned model "
                                "(written by toolpuppet calibrate posture)", file=source)
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError, EOFError) as e:
        raise ConfigError(None, f"not a readable .npz model ({e})", file=source) from None
    with archive:
        members = archive.infolist()
        if len(members) > _MAX_MEMBERS:
            raise ConfigError(None, f"holds {len(members)} arrays; a learned model has {len(LearnedMap._KEYS)}",
                              file=source)
        if sum(m.file_size for m in members) > limit:
            raise ConfigError(None, f"unpacks to {format_size(sum(m.file_size for m in members))}, more than "
                                    f"the {format_size(limit)} a learned model may (a zip bomb?)", file=source)
        arrays = {}
        for m in members:
            key = m.filename.removesuffix(".npy")
            try:
                with archive.open(m) as f:
                    version = np.lib.format.read_magic(f)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(f)
                    if dtype.hasobject:
                        raise ConfigError(key, "holds Python objects (pickled), not numbers or names",
                                          file=source)
                    need = math.prod(shape) * dtype.itemsize
                    if need != m.file_size - f.tell():
                        raise ConfigError(key, f"declares {shape} of {dtype} ({need} bytes) but holds "
                                               f"{m.file_size - f.tell()}", file=source)
                with archive.open(m) as f:
                    arrays[key] = np.lib.format.read_array(f, allow_pickle=False)
            except ConfigError:
                raise
            except (OSError, ValueError, EOFError, zipfile.BadZipFile, NotImplementedError) as e:
                raise ConfigError(key, f"cannot be read ({type(e).__name__}: {e})", file=source) from None
    return arrays
