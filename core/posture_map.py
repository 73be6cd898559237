"""Posture maps: blend parameters → trunk posture parameters (MET step S104, claim 2).

A posture map takes the blend parameters of a frame batch (name → array of shape (N,), e.g. the
wrist-midpoint height ``Z`` for the drill, the distance ``L`` for the bat) and returns the trunk's
posture parameters (name → array (N,), e.g. ``bend`` and ``squat``). The text names three kinds:

* :class:`TableMap` — values authored at nodes; piecewise-linear interpolation in 1-D, bilinear on
  a grid in 2-D; exact at the nodes; inputs clamped to the node range (constant extrapolation).
* :class:`FunctionMap` — one restricted arithmetic expression per output
  (:mod:`toolpuppet.core.expression`), over the inputs and the profile's constants; the worked
  examples: twist = 2·atan(L); offset = (1/10)·(L/L0); side bend = k·X; squat = m·Z − n·X.
* :class:`~toolpuppet.core.learned_map.LearnedMap` (core.learned_map) — a polyharmonic/RBF
  interpolant with an affine tail fitted with numpy to example (blend parameter → posture) pairs.

:class:`JoinedMap` puts maps over the same inputs side by side, each giving its own outputs (a
learned map joined with an authored table for what its clips do not cover).

Every map is batched: the inputs broadcast together and every output has their broadcast shape, so
one call serves one frame (scalars) or N; `PostureMap.call_floats` serves one frame on Python floats.
Inputs not named by the map are ignored. core.posture_config builds a map from a tool profile's
``[posture]`` table. Everything here is pure.
"""

from __future__ import annotations

import abc
from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .config_reader import show_value
from .expression import Expression, compile_expression

__all__ = ["PostureMap", "TableMap", "FunctionMap", "JoinedMap"]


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
        raise ValueError(f"{what} must be a list of names, not the string {show_value(names)}")
    out = tuple(names)
    for n in out:
        if not isinstance(n, str) or not n.isidentifier():
            raise ValueError(f"{what}: {show_value(n)} is not a valid name")
    if len(set(out)) != len(out):
        dup = next(n for n in out if out.count(n) > 1)
        raise ValueError(f"{what}: {show_value(dup)} is listed twice")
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
# joined


class JoinedMap(PostureMap):
    """Several maps over the same inputs, each giving its own outputs: a learned map fitted where
    motion capture shows the body, joined with an authored table or function for what no clip
    covers (the hammer's bend and squat over nail heights its one clip never reached).

    ``JoinedMap(learned, table)``; the outputs are the maps' in order and must not overlap.
    """

    def __init__(self, *maps: PostureMap) -> None:
        if len(maps) < 2:
            raise ValueError(f"a joined map needs at least 2 maps, got {len(maps)}")
        self.maps = maps
        self.inputs = maps[0].inputs
        for m in maps[1:]:
            if m.inputs != self.inputs:
                raise ValueError(f"inputs: {type(m).__name__} reads {', '.join(m.inputs)}, the "
                                 f"{type(maps[0]).__name__} {', '.join(self.inputs)}")
        self.outputs = _names([o for m in maps for o in m.outputs], "outputs")

    def _evaluate(self, x):
        return {k: v for m in self.maps for k, v in m._evaluate(x).items()}

    def _evaluate_floats(self, x):
        out = self.maps[0]._evaluate_floats(x)
        for m in self.maps[1:]:
            out.update(m._evaluate_floats(x))
        return out
