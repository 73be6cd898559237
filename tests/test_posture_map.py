"""Posture maps: table, function, learned (core.posture_map, core.learned_map); the [posture] config factory (core.posture_config)."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from toolpuppet.core.errors import ConfigError, ExpressionError
from toolpuppet.core.learned_map import LEARNED_FORMAT_VERSION, LearnedMap
from toolpuppet.core.posture_config import posture_map_from_config
from toolpuppet.core.posture_map import FunctionMap, PostureMap, TableMap

Z_NODES = [0.6, 0.9, 1.2]
BEND = [0.5, 0.2, 0.0]
SQUAT = [0.8, 0.4, 0.0]


def drill_table() -> TableMap:
    return TableMap(["Z"], Z_NODES, {"bend": BEND, "squat": SQUAT})


XN = np.array([-0.5, 0.0, 0.25, 1.0])
YN = np.array([0.4, 0.8, 1.6])
GRID = np.array([[0.0, 1.0, 4.0], [2.0, -1.0, 0.5], [3.0, 3.5, 2.0], [-2.0, 0.0, 1.0]])


def grid_table() -> TableMap:
    return TableMap(["X", "Z"], [XN, YN], {"squat": GRID, "twice": 2 * GRID})


# --- table -----------------------------------------------------------------------------------


def test_all_maps_share_the_interface():
    assert isinstance(drill_table(), PostureMap)
    assert isinstance(FunctionMap(["L"], {"twist": "2*atan(L)"}), PostureMap)
    assert drill_table().inputs == ("Z",) and drill_table().outputs == ("bend", "squat")


def test_table_1d_exact_at_nodes():
    out = drill_table()({"Z": np.array(Z_NODES)})
    np.testing.assert_array_equal(out["bend"], BEND)
    np.testing.assert_array_equal(out["squat"], SQUAT)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.integers(1, 30), elements=st.floats(0.6, 1.2)))
def test_table_1d_linear_between_nodes(z):
    out = drill_table()({"Z": z})
    np.testing.assert_allclose(out["bend"], np.interp(z, Z_NODES, BEND), rtol=0, atol=1e-15)
    np.testing.assert_allclose(out["squat"], np.interp(z, Z_NODES, SQUAT), rtol=0, atol=1e-15)


def test_table_1d_midpoints_and_clamping():
    out = drill_table()({"Z": np.array([0.75, 1.05, -10.0, 0.0, 1.3, 99.0])})
    np.testing.assert_allclose(out["bend"], [0.35, 0.1, 0.5, 0.5, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(out["squat"], [0.6, 0.2, 0.8, 0.8, 0.0, 0.0], atol=1e-15)


def test_table_batch_shapes_and_extra_inputs_ignored():
    t = drill_table()
    assert t({"Z": 0.9})["bend"].shape == ()
    assert t({"Z": 0.9})["bend"] == 0.2
    out = t({"Z": np.full(7, 0.9), "L": np.zeros(7)})
    assert out["squat"].shape == (7,)
    with pytest.raises(KeyError, match="'Z'"):
        t({"X": np.zeros(3)})


def test_table_2d_exact_at_grid_nodes():
    t = grid_table()
    xi, yj = np.meshgrid(XN, YN, indexing="ij")
    out = t({"X": xi.ravel(), "Z": yj.ravel()})
    np.testing.assert_array_equal(out["squat"], GRID.ravel())
    np.testing.assert_array_equal(out["twice"], 2 * GRID.ravel())


def test_table_2d_midpoints():
    t = grid_table()
    xm, ym = 0.5 * (XN[:-1] + XN[1:]), 0.5 * (YN[:-1] + YN[1:])
    # cell centres: the mean of the four corners
    xc, yc = np.meshgrid(xm, ym, indexing="ij")
    centre = 0.25 * (GRID[:-1, :-1] + GRID[1:, :-1] + GRID[:-1, 1:] + GRID[1:, 1:])
    np.testing.assert_allclose(t({"X": xc, "Z": yc})["squat"], centre, rtol=0, atol=1e-14)
    # edge midpoints along X at a Z node: the mean of the two ends
    xe, ye = np.meshgrid(xm, YN, indexing="ij")
    edge = 0.5 * (GRID[:-1, :] + GRID[1:, :])
    np.testing.assert_allclose(t({"X": xe, "Z": ye})["squat"], edge, rtol=0, atol=1e-14)
    assert t({"X": xe, "Z": ye})["squat"].shape == edge.shape


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.5, 1.0), st.floats(0.4, 1.6))
def test_table_2d_bilinear_reference(x, y):
    """Against an independent bilinear formula; and linear along each axis (separability)."""
    i = min(np.searchsorted(XN, x, side="right") - 1, len(XN) - 2)
    j = min(np.searchsorted(YN, y, side="right") - 1, len(YN) - 2)
    tx = (x - XN[i]) / (XN[i + 1] - XN[i])
    ty = (y - YN[j]) / (YN[j + 1] - YN[j])
    ref = ((1 - tx) * (1 - ty) * GRID[i, j] + tx * (1 - ty) * GRID[i + 1, j]
           + (1 - tx) * ty * GRID[i, j + 1] + tx * ty * GRID[i + 1, j + 1])
    assert grid_table()({"X": x, "Z": y})["squat"] == pytest.approx(ref, abs=1e-13)


def test_table_2d_clamps_outside():
    t = grid_table()
    out = t({"X": np.array([-5.0, 5.0, -5.0, 5.0, 0.0]), "Z": np.array([0.0, 0.0, 9.0, 9.0, 9.0])})
    np.testing.assert_array_equal(out["squat"], [GRID[0, 0], GRID[-1, 0], GRID[0, -1],
                                                 GRID[-1, -1], GRID[1, -1]])


@pytest.mark.parametrize(
    "nodes, fragment",
    [
        ([0.6, 0.6, 1.2], "strictly increasing"),
        ([0.6, 1.2, 0.9], "strictly increasing"),
        ([0.6], "at least 2"),
        ([0.6, np.nan, 1.2], "finite"),
    ],
)
def test_table_bad_nodes_refused(nodes, fragment):
    with pytest.raises(ValueError, match=fragment):
        TableMap(["Z"], nodes, {"bend": [0.0] * len(nodes)})


def test_table_bad_values_refused():
    with pytest.raises(ValueError, match="'bend'.*shape"):
        TableMap(["Z"], Z_NODES, {"bend": [0.0, 1.0]})
    with pytest.raises(ValueError, match="'squat'.*shape"):
        TableMap(["X", "Z"], [XN, YN], {"squat": GRID.T})


# --- function --------------------------------------------------------------------------------


rng = np.random.default_rng(7)
L = rng.uniform(0.0, 3.0, 101)
X = rng.uniform(-0.8, 0.8, 101)
Z = rng.uniform(0.2, 1.6, 101)


def test_function_map_bat_formulas_exact():
    L0 = 1.25
    fm = FunctionMap(["L"], {"twist": "2*atan(L)", "offset": "(1/10)*(L/L0)"}, {"L0": L0})
    out = fm({"L": L})
    np.testing.assert_array_equal(out["twist"], 2 * np.arctan(L))
    np.testing.assert_array_equal(out["offset"], (1 / 10) * (L / L0))
    assert fm.outputs == ("twist", "offset")


def test_function_map_rag_formulas_exact():
    k, m, n = 0.9, 1.1, 0.35
    fm = FunctionMap(["X", "Z"], {"side_bend": "k*X", "squat": "m*Z - n*X"},
                     {"k": k, "m": m, "n": n})
    out = fm({"X": X, "Z": Z})
    np.testing.assert_array_equal(out["side_bend"], k * X)
    np.testing.assert_array_equal(out["squat"], m * Z - n * X)


def test_function_map_constant_output_broadcasts():
    out = FunctionMap(["L"], {"zero": "0", "twist": "atan(L)"})({"L": L})
    assert out["zero"].shape == L.shape and not out["zero"].any()


def test_function_map_refuses_bad_expression():
    with pytest.raises(ExpressionError, match="'__import__'"):
        FunctionMap(["L"], {"twist": "__import__('os')"})


# --- learned ---------------------------------------------------------------------------------


def _table_samples(t: TableMap, z):
    out = t({"Z": z})
    return np.stack([out[k] for k in t.outputs], axis=-1)


def test_learned_reproduces_table_on_held_out_points():
    t = drill_table()
    z = np.random.default_rng(3).uniform(0.6, 1.2, 40)
    lm = LearnedMap.fit(["Z"], list(t.outputs), z, _table_samples(t, z))
    held_out = np.linspace(z.min(), z.max(), 301)  # inside the training range (clamped beyond)
    got = lm({"Z": held_out})
    ref = t({"Z": held_out})
    # the table has a kink at Z = 0.9 that a smooth interpolant rounds off: ≤ 0.01 (≈ 1.3% of
    # the output range); away from the kink it is much closer
    for k in t.outputs:
        assert np.max(np.abs(got[k] - ref[k])) < 0.01
        away = np.abs(held_out - 0.9) > 0.05
        assert np.max(np.abs(got[k] - ref[k])[away]) < 2e-3


def test_learned_reproduces_2d_table():
    t = TableMap(["X", "Z"], [[-0.8, 0.0, 0.8], [0.2, 0.9, 1.6]],
                 {"squat": [[1.0, 0.5, 0.0], [0.9, 0.45, 0.0], [1.0, 0.6, 0.2]]})
    r = np.random.default_rng(5)
    Xs = np.column_stack([r.uniform(-0.8, 0.8, 120), r.uniform(0.2, 1.6, 120)])
    Ys = t({"X": Xs[:, 0], "Z": Xs[:, 1]})["squat"]
    lm = LearnedMap.fit(["X", "Z"], ["squat"], Xs, Ys)
    P = np.column_stack([r.uniform(-0.7, 0.7, 200), r.uniform(0.3, 1.5, 200)])
    err = lm({"X": P[:, 0], "Z": P[:, 1]})["squat"] - t({"X": P[:, 0], "Z": P[:, 1]})["squat"]
    assert np.max(np.abs(err)) < 0.03


FIVE_Z = np.array([0.6, 0.75, 0.9, 1.05, 1.2])


@pytest.mark.parametrize(
    "y",
    [
        np.array([0.5, 0.35, 0.2, 0.1, 0.0]),  # the drill's bend, kinked
        np.tanh(5 * (FIVE_Z - 0.9)),  # smooth sigmoid
        np.array([0.0, 0.1, 0.4, 0.9, 1.0]),
    ],
)
@pytest.mark.parametrize("kernel", ["thin_plate", "linear"])
def test_learned_five_pairs_interpolate(y, kernel):
    """The default (thin-plate) and the linear kernel keep monotone data between neighbours on
    these shapes; cubic does not on the third (it overshoots ~0.2%), so it is not the default."""
    lm = LearnedMap.fit(["Z"], ["bend"], FIVE_Z, y, kernel=kernel)
    np.testing.assert_allclose(lm({"Z": FIVE_Z})["bend"], y, rtol=0, atol=1e-6)
    for a, b, ya, yb in zip(FIVE_Z[:-1], FIVE_Z[1:], y[:-1], y[1:]):
        between = lm({"Z": np.linspace(a, b, 51)})["bend"]
        assert np.all(between >= min(ya, yb) - 1e-9)
        assert np.all(between <= max(ya, yb) + 1e-9)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, 5, elements=st.floats(0.05, 1.0)))
def test_learned_linear_kernel_never_overshoots(steps):
    """kernel='linear' in 1-D is piecewise linear: any monotone data stays between neighbours."""
    y = np.cumsum(steps)
    lm = LearnedMap.fit(["Z"], ["s"], FIVE_Z, y, kernel="linear")
    z = np.linspace(0.6, 1.2, 241)
    out = lm({"Z": z})["s"]
    assert np.all(np.diff(out) >= -1e-9)
    np.testing.assert_allclose(lm({"Z": FIVE_Z})["s"], y, atol=1e-9)


def test_learned_clamps_outside_training_range():
    y = np.array([0.5, 0.35, 0.2, 0.1, 0.0])
    lm = LearnedMap.fit(["Z"], ["bend"], FIVE_Z, y)
    out = lm({"Z": np.array([-100.0, 0.0, 0.6, 1.2, 2.0, 1e6])})["bend"]
    np.testing.assert_allclose(out, [0.5, 0.5, 0.5, 0.0, 0.0, 0.0], atol=1e-9)


def test_learned_smoothing_averages_noise():
    r = np.random.default_rng(11)
    z = np.sort(r.uniform(0.6, 1.2, 150))
    y = 0.5 * z + r.normal(0.0, 0.02, z.size)
    rough = LearnedMap.fit(["Z"], ["y"], z, y)
    smooth = LearnedMap.fit(["Z"], ["y"], z, y, smoothing=1e-3)
    zz = np.linspace(0.62, 1.18, 200)
    e_rough = np.abs(rough({"Z": zz})["y"] - 0.5 * zz).max()
    e_smooth = np.abs(smooth({"Z": zz})["y"] - 0.5 * zz).max()
    assert e_smooth < 0.02 < e_rough


def test_learned_fit_refuses_bad_shapes():
    with pytest.raises(ValueError, match="X"):
        LearnedMap.fit(["X", "Z"], ["s"], np.zeros((5, 3)), np.zeros(5))
    with pytest.raises(ValueError, match="samples"):
        LearnedMap.fit(["Z"], ["s"], np.zeros(5), np.zeros(4))


def _fitted() -> LearnedMap:
    r = np.random.default_rng(2)
    Xs = r.uniform(0.0, 1.0, (30, 2))
    Ys = np.column_stack([np.sin(3 * Xs[:, 0]) + Xs[:, 1], Xs[:, 0] * Xs[:, 1]])
    return LearnedMap.fit(["X", "Z"], ["bend", "squat"], Xs, Ys, smoothing=1e-8)


def test_learned_save_load_round_trip(tmp_path):
    lm = _fitted()
    path = tmp_path / "bat_posture.npz"
    lm.save(path)
    assert path.exists()  # saved under the name given
    back = LearnedMap.load(path)
    P = {"X": np.linspace(-0.2, 1.2, 57), "Z": np.linspace(1.1, -0.1, 57)}
    a, b = lm(P), back(P)
    for k in lm.outputs:
        np.testing.assert_array_equal(a[k], b[k])
    assert (back.inputs, back.outputs, back.kernel) == (lm.inputs, lm.outputs, lm.kernel)


def test_learned_load_corrupt_file_names_file(tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"PK\x03\x04 this is not really a zip archive")
    with pytest.raises(ConfigError, match="broken.npz") as info:
        LearnedMap.load(bad)
    assert info.value.file == str(bad)
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(ConfigError, match="notes.npz"):
        LearnedMap.load(text)
    with pytest.raises(ConfigError, match="missing.npz.*not found"):
        LearnedMap.load(tmp_path / "missing.npz")


def test_learned_load_truncated_file(tmp_path):
    good = tmp_path / "good.npz"
    _fitted().save(good)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ConfigError, match="cut.npz"):
        LearnedMap.load(cut)


def _rewrite(path, drop=(), **replace):
    arrays = dict(np.load(path, allow_pickle=False))
    for k in drop:
        arrays.pop(k)
    arrays.update(replace)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize(
    "drop, replace, key",
    [
        (("weights",), {}, "weights"),
        (("format_version",), {}, "format_version"),
        ((), {"format_version": np.array(LEARNED_FORMAT_VERSION + 1)}, "format_version"),
        ((), {"kind": np.array("mlp")}, "kind"),
        ((), {"weights": np.zeros((3, 2))}, "weights"),
        ((), {"centres": np.array(["a", "b"])}, "centres"),
        ((), {"kernel": np.array("spline")}, "kernel"),
        ((), {"inputs": np.array([1.0, 2.0])}, "inputs"),
    ],
)
def test_learned_load_bad_keys_named(tmp_path, drop, replace, key):
    path = tmp_path / "model.npz"
    _fitted().save(path)
    _rewrite(path, drop, **replace)
    with pytest.raises(ConfigError) as info:
        LearnedMap.load(path)
    assert info.value.key == key
    assert str(info.value).startswith(f"{path}: {key}: ")


def test_learned_load_refuses_pickled_object(tmp_path):
    path = tmp_path / "evil.npz"
    with open(path, "wb") as f:
        np.savez(f, format_version=np.array(1), weights=np.array([object()], dtype=object))
    with pytest.raises(ConfigError, match="evil.npz"):
        LearnedMap.load(path)


# --- config factory --------------------------------------------------------------------------


def test_config_table_1d():
    cfg = {"kind": "table", "inputs": ["Z"],
           "table": {"nodes": Z_NODES, "bend": BEND, "squat": SQUAT}}
    pm = posture_map_from_config(cfg, base_dir=None, constants={})
    assert isinstance(pm, TableMap) and pm.outputs == ("bend", "squat")
    np.testing.assert_array_equal(pm({"Z": np.array(Z_NODES)})["squat"], SQUAT)


def test_config_table_2d():
    cfg = {"kind": "table", "inputs": ["X", "Z"],
           "table": {"nodes": [XN.tolist(), YN.tolist()], "squat": GRID.tolist()}}
    pm = posture_map_from_config(cfg, base_dir=None, constants={})
    np.testing.assert_array_equal(pm({"X": XN[2], "Z": YN[1]})["squat"], GRID[2, 1])


def test_config_function_with_constants():
    cfg = {"kind": "function", "inputs": ["L"],
           "function": {"twist": "2*atan(L)", "offset": "(1/10)*(L/L0)"}}
    pm = posture_map_from_config(cfg, base_dir=None, constants={"L0": 0.9})
    out = pm({"L": L})
    np.testing.assert_array_equal(out["offset"], (1 / 10) * (L / 0.9))


def test_config_learned_relative_to_base_dir(tmp_path):
    lm = _fitted()
    lm.save(tmp_path / "bat_posture.npz")
    cfg = {"kind": "learned", "inputs": ["X", "Z"], "learned": {"model": "bat_posture.npz"}}
    pm = posture_map_from_config(cfg, base_dir=tmp_path, constants={})
    P = {"X": np.array([0.3]), "Z": np.array([0.7])}
    np.testing.assert_array_equal(pm(P)["bend"], lm(P)["bend"])


TABLE = {"nodes": Z_NODES, "bend": BEND}


@pytest.mark.parametrize(
    "cfg, key, fragment",
    [
        ({"inputs": ["Z"], "table": TABLE}, "posture.kind", "missing"),
        ({"kind": "spline", "inputs": ["Z"]}, "posture.kind", "'spline'"),
        ({"kind": "table", "table": TABLE}, "posture.inputs", "missing"),
        ({"kind": "table", "inputs": "Z", "table": TABLE}, "posture.inputs", "list"),
        ({"kind": "table", "inputs": ["Z", "Z"], "table": TABLE}, "posture.inputs", "twice"),
        ({"kind": "table", "inputs": ["Z"]}, "posture.table", "missing"),
        ({"kind": "table", "inputs": ["Z"], "tabel": TABLE}, "posture.tabel", "unknown key"),
        ({"kind": "table", "inputs": ["Z"], "table": {"bend": BEND}}, "posture.table.nodes",
         "missing"),
        ({"kind": "table", "inputs": ["Z"], "table": {"nodes": [0.6, 1.2, 0.9], "bend": BEND}},
         "posture.table.nodes", "strictly increasing"),
        ({"kind": "table", "inputs": ["Z"], "table": {"nodes": [0.6, "a", 0.9], "bend": BEND}},
         "posture.table.nodes", "number"),
        ({"kind": "table", "inputs": ["X", "Z"],
          "table": {"nodes": [[0.0, 1.0], [2.0, 1.0]], "s": [[0, 0], [0, 0]]}},
         "posture.table.nodes[1]", "strictly increasing"),
        ({"kind": "table", "inputs": ["Z"], "table": {"nodes": Z_NODES, "bend": [0.5, 0.2]}},
         "posture.table.bend", "3 values"),
        ({"kind": "table", "inputs": ["Z"], "table": {"nodes": Z_NODES, "bend": [0.5, True, 0]}},
         "posture.table.bend", "number"),
        ({"kind": "table", "inputs": ["Z"], "table": {"nodes": Z_NODES}}, "posture.table",
         "no output"),
        ({"kind": "table", "inputs": ["Z"], "outputs": ["bend", "squat"], "table": TABLE},
         "posture.outputs", "squat"),
        ({"kind": "table", "inputs": ["X", "Y", "Z"], "table": TABLE}, "posture.inputs",
         "1 or 2"),
        ({"kind": "function", "inputs": ["L"], "function": {"twist": "2*atan(L) + Q"}},
         "posture.function.twist", "'Q'"),
        ({"kind": "function", "inputs": ["L"], "function": {"twist": "__import__('os')"}},
         "posture.function.twist", "'__import__'"),
        ({"kind": "function", "inputs": ["L"], "function": {"twist": 2.0}},
         "posture.function.twist", "string"),
        ({"kind": "learned", "inputs": ["Z"], "learned": {}}, "posture.learned.model",
         "missing"),
        ({"kind": "learned", "inputs": ["Z"], "learned": {"model": "nope.npz"}},
         "posture.learned.model", "nope.npz"),
    ],
)
def test_config_errors_name_the_key(tmp_path, cfg, key, fragment):
    with pytest.raises(ConfigError) as info:
        posture_map_from_config(cfg, base_dir=tmp_path, constants={"L0": 1.0}, file="drill.toml")
    e = info.value
    assert e.key == key, str(e)
    assert e.file == "drill.toml"
    assert str(e).startswith(f"drill.toml: {key}: ")
    assert fragment in e.reason, str(e)


def test_config_learned_inputs_must_match_model(tmp_path):
    _fitted().save(tmp_path / "m.npz")
    cfg = {"kind": "learned", "inputs": ["L"], "learned": {"model": "m.npz"}}
    with pytest.raises(ConfigError) as info:
        posture_map_from_config(cfg, base_dir=tmp_path, constants={})
    assert info.value.key == "posture.inputs"


def test_config_error_message_format():
    e = ConfigError("posture.table.nodes", "must be strictly increasing", file="drill.toml")
    assert str(e) == "drill.toml: posture.table.nodes: must be strictly increasing"
    assert str(ConfigError("posture.kind", "missing")) == "posture.kind: missing"
    assert str(e.with_file("bat.toml")).startswith("bat.toml: posture.table.nodes")


def test_corrupt_zip_member(tmp_path):
    """A zip whose member is not a valid .npy array is refused naming the file."""
    path = tmp_path / "odd.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("weights.npy", b"garbage")
    with pytest.raises(ConfigError, match="odd.npz"):
        LearnedMap.load(path)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=8, unique=True),
       st.data())
def test_table_exact_at_nodes_hypothesis(nodes, data):
    """Bit-exact node values for arbitrary values, including the last node (t = 1)."""
    nodes = sorted(nodes)
    vals = data.draw(arrays(np.float64, len(nodes), elements=st.floats(-10, 10)))
    t = TableMap(["Z"], nodes, {"v": vals})
    np.testing.assert_array_equal(t({"Z": np.array(nodes)})["v"], vals)


@pytest.mark.parametrize("kernel", LearnedMap.KERNELS)
def test_one_frame_float_path_matches_the_array_path(kernel):
    """call_floats (the live loop's one frame) gives the array call's figures for every kind of
    map, inside the range, outside it (clamped) and on the training samples."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1.0, 1.0, (12, 2))
    Y = np.stack([np.sin(2 * X[:, 0]) + X[:, 1], X[:, 0] * X[:, 1]], axis=1)
    maps = [
        drill_table(), grid_table(),
        FunctionMap(["X", "Z"], {"side_bend": "k*X", "squat": "m*Z - n*X"}, {"k": 0.5, "m": 1.2, "n": 0.3}),
        LearnedMap.fit(["X", "Z"], ["a", "b"], X, Y, kernel=kernel, epsilon=1.5),
    ]
    points = np.concatenate([rng.uniform(-2.0, 2.0, (30, 2)), X])
    for m in maps:
        for x, z in points:
            params = {"X": float(x), "Z": float(z)}
            ref = m({k: np.array([v]) for k, v in params.items()})
            got = m.call_floats(params)
            assert got.keys() == ref.keys()
            for k in ref:
                assert type(got[k]) is float
                assert got[k] == pytest.approx(float(np.ravel(ref[k])[0]), abs=1e-12)
