"""A posture map from a tool profile's ``[posture]`` table (core.posture_map, core.learned_map).

I/O note: the ``learned`` kind reads its ``.npz`` model (`LearnedMap.load`); the rest is pure.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from .config_reader import show_value
from .errors import ConfigError, ExpressionError
from .expression import compile_expression
from .learned_map import LearnedMap
from .posture_map import FunctionMap, JoinedMap, PostureMap, TableMap, _check_nodes, _names

__all__ = ["posture_map_from_config", "check_posture_map"]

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
    * ``learned``: ``model``, a .npz path relative to `base_dir` (or absolute), and optionally
      ``plus = "table"`` or ``"function"``: that sub-table's outputs are joined to the model's
      (`JoinedMap`), authored where the model's clips show nothing (it clamps its inputs to them).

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
        raise err("kind", f"{show_value(kind)} is not one of 'table', 'function', 'learned'")
    if "inputs" not in cfg:
        raise err("inputs", "missing (a list of blend-parameter names)")
    try:
        inputs = _names(_list(cfg["inputs"]), "inputs")
    except (ValueError, TypeError) as e:
        raise err("inputs", str(e).removeprefix("inputs: ")) from None
    section = cfg.get(kind)
    if section is None:
        raise err(kind, f"missing (kind = {show_value(kind)} needs a [{prefix}.{kind}] table)")
    if not isinstance(section, Mapping):
        raise err(kind, f"must be a table, got {type(section).__name__}")

    if kind == "table":
        pm = _table_from_config(section, inputs, err)
    elif kind == "function":
        pm = _function_from_config(section, inputs, constants, err)
    else:
        pm = _learned_from_config(section, inputs, base_dir, err)
        plus = section.get("plus")
        if plus is not None:
            pm = _joined(pm, plus, cfg, inputs, constants, err)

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


_FLOAT_MAX = int(np.finfo(float).max)     # compared with ints exactly (an int > a float converts it)


def _numbers(v, ndim: int) -> np.ndarray:
    """A float array of `ndim` dimensions from nested lists of int/float (no bools, no strings)."""
    def check(x, depth):
        if depth == ndim:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ValueError(f"expected a number, got {show_value(x)}")
            if isinstance(x, int) and abs(x) > _FLOAT_MAX:      # float(x) would raise OverflowError
                raise ValueError(f"{show_value(x)} is not finite as a float")
            return
        if isinstance(x, (str, bytes)) or not isinstance(x, Sequence):
            raise ValueError(f"expected a {'list' if depth + 1 == ndim else 'list of lists'}, "
                             f"got {show_value(x)}")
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
            raise err(f"function.{name}", f"must be an expression string, got {show_value(text)}")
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


def _joined(model: LearnedMap, plus, cfg, inputs, constants, err) -> JoinedMap:
    """The learned `model` joined with the [posture.<plus>] sub-table's map."""
    if plus not in ("table", "function"):
        raise err("learned.plus", f"{show_value(plus)} is not one of 'table', 'function'")
    section = cfg.get(plus)
    if not isinstance(section, Mapping):
        raise err(plus, f"missing (learned.plus = {show_value(plus)} needs a [posture.{plus}] table)")
    authored = (_table_from_config(section, inputs, err) if plus == "table"
                else _function_from_config(section, inputs, constants, err))
    both = sorted(set(model.outputs) & set(authored.outputs))
    if both:
        raise err(f"{plus}.{both[0]}", "is an output of the learned model too (each name comes from one map)")
    return JoinedMap(model, authored)


def _learned_from_config(section, inputs, base_dir, err) -> LearnedMap:
    unknown = sorted(set(section) - {"model", "plus"})
    if unknown:
        raise err(f"learned.{unknown[0]}", "unknown key (expected: model, plus)")
    model = section.get("model")
    if model is None:
        raise err("learned.model", "missing (path of the .npz model, relative to the profile)")
    if not isinstance(model, str) or not model:
        raise err("learned.model", f"must be a file path string, got {show_value(model)}")
    path = model if base_dir is None or os.path.isabs(model) else os.path.join(base_dir, model)
    try:
        pm = LearnedMap.load(path)
    except ConfigError as e:
        raise err("learned.model", f"cannot load {e}") from e
    if tuple(pm.inputs) != tuple(inputs):
        raise err("inputs", f"are {', '.join(inputs)} but the model {model} was fitted on "
                  f"{', '.join(pm.inputs)}")
    return pm


POSTURE_LIMIT = 1e4
"""Largest posture-parameter magnitude accepted from a map (they are radians, metres and ratios:
anything near this is a typo, and the posture smoothing would overflow on values near 1e308)."""


def check_posture_map(pm: PostureMap, samples: Mapping[str, np.ndarray], *, prefix: str = "posture",
                      limit: float = POSTURE_LIMIT) -> None:
    """Refuse a map that gives a non-finite or implausibly large posture anywhere on a grid.

    `samples` holds, per input, the values it can take (e.g. from the profile's geometry); the map
    is evaluated on their full grid, and a table's nodes and the midpoints between them are added
    to its inputs' values. ConfigError names the output's key (``posture.function.twist``), the
    value and the inputs that gave it.
    """
    axes = []
    for i, name in enumerate(pm.inputs):
        v = np.asarray(samples[name], dtype=float)
        if isinstance(pm, TableMap):
            nodes = pm.nodes[i]
            v = np.union1d(v, np.concatenate([nodes, (nodes[:-1] + nodes[1:]) / 2]))
        axes.append(v)
    grid = [a.reshape(-1) for a in np.meshgrid(*axes, indexing="ij")]
    with np.errstate(all="ignore"):
        out = pm(dict(zip(pm.inputs, grid)))
    kind = {TableMap: "table", FunctionMap: "function"}.get(type(pm))
    for name in pm.outputs:
        y = np.asarray(out[name], dtype=float)
        bad = ~(np.abs(y) <= limit)
        if bad.any():
            i = int(np.argmax(bad))
            at = ", ".join(f"{n} = {g[i]:.3g}" for n, g in zip(pm.inputs, grid))
            span = "; ".join(f"{n} in [{a.min():.3g}, {a.max():.3g}]" for n, a in zip(pm.inputs, axes))
            what = "is not finite" if not np.isfinite(y[i]) else f"exceeds ±{limit:g}"
            key = f"{prefix}.{kind}.{name}" if kind else f"{prefix}.learned.model"
            raise ConfigError(key, f"{what} ({y[i]:.3g}) at {at} (checked where the blend "
                                   f"parameters can be: {span})")
