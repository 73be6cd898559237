"""Tests for toolpuppet.core.balance: centre of mass, support polygon and margin, foot skate."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.core import balance as B
from toolpuppet.core import metrics as M

NAMES = [
    "pelvis", "spine1", "spine2", "spine3", "neck", "head",
    *(f"{s}{j}" for s in ("l_", "r_")
      for j in ("clavicle", "shoulder", "elbow", "wrist", "hand", "hip", "knee", "ankle", "toe")),
]
IDX = {n: i for i, n in enumerate(NAMES)}
H = 1.75  # stature (m)
FOOT_LENGTH, FOOT_WIDTH = 0.26, 0.10
ANKLE_H, TOE_H = 0.039 * H, 0.02


def standing_pose(stature: float = H) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric upright stance, arms hanging; heights as fractions of stature from de Leva's
    segment lengths (trunk, head) and Winter's anthropometry (limbs). Returns (positions, vertex)."""
    h = stature
    p = np.zeros((len(NAMES), 3))
    mid = {"pelvis": 0.53, "spine1": 0.596, "spine2": 0.66, "spine3": 0.72, "neck": 0.86, "head": 0.91}
    for n, z in mid.items():
        p[IDX[n]] = [0.0, 0.0, z * h]
    for s, y in (("l_", 1.0), ("r_", -1.0)):
        side = {
            "clavicle": (0.0, 0.03, 0.83), "shoulder": (0.0, 0.129, 0.818),
            "elbow": (0.0, 0.135, 0.630), "wrist": (0.0, 0.135, 0.485), "hand": (0.02, 0.135, 0.44),
            "hip": (0.0, 0.05, 0.512), "knee": (0.0, 0.05, 0.285), "ankle": (0.0, 0.05, 0.039),
        }
        for j, (fx, fy, fz) in side.items():
            p[IDX[s + j]] = [fx * h, y * fy * h, fz * h]
        p[IDX[s + "toe"]] = [0.15, y * 0.05 * h, TOE_H]
    return p, np.array([0.0, 0.0, h])


def mirror(p: np.ndarray) -> np.ndarray:
    """Reflect across the sagittal plane (y → −y) and swap left/right joints."""
    q = p.copy()
    q[..., 1] *= -1
    perm = [IDX[n.replace("l_", "R").replace("r_", "l_").replace("R", "r_")] if n[:2] in ("l_", "r_") else IDX[n] for n in NAMES]
    return q[..., perm, :]


# ------------------------------------------------------------------ centre of mass

def test_mass_fractions_sum_to_one():
    f = B.mass_fractions()
    assert np.isclose(sum(f.values()), 1.0, atol=1e-12)
    assert all(v > 0 for v in f.values())
    assert len(f) == 4 + 2 * 6


def test_standing_com_on_symmetry_plane_and_plausible_height():
    p, top = standing_pose()
    com = B.segment_com(p[None], NAMES, head_top=top)
    assert com.shape == (1, 3)
    assert abs(com[0, 1]) < 1e-12
    assert 0.53 < com[0, 2] / H < 0.58
    # between the heel line and the toes
    assert -0.05 < com[0, 0] < 0.15
    # the default vertex estimate is also plausible
    com_default = B.segment_com(p, NAMES)
    assert 0.53 < com_default[2] / H < 0.58


def test_com_scales_with_stature():
    p1, t1 = standing_pose(1.60)
    k = 1.90 / 1.60
    c1 = B.segment_com(p1, NAMES, head_top=t1)
    c2 = B.segment_com(k * p1, NAMES, head_top=k * t1)
    assert np.allclose(c2, k * c1)


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.lists(finite, min_size=3 * len(NAMES) * 2, max_size=3 * len(NAMES) * 2),
       st.tuples(finite, finite, finite))
def test_com_mirror_and_translation_equivariant(vals, shift):
    p = np.array(vals).reshape(2, len(NAMES), 3)
    c = B.segment_com(p, NAMES)
    cm = B.segment_com(mirror(p), NAMES)
    assert np.allclose(cm, c * [1, -1, 1], atol=1e-12)
    ct = B.segment_com(p + np.array(shift), NAMES)
    assert np.allclose(ct, c + np.array(shift), atol=1e-12)
    # a mirror-symmetric configuration has its COM on the plane y = 0
    sym = 0.5 * (p + mirror(p))
    assert np.allclose(B.segment_com(sym, NAMES)[:, 1], 0.0, atol=1e-12)


# de Leva (1996) Table 4, male: segment → (mass %, COM % from the proximal end), copied from the
# paper independently of the module's table, with the skeleton's stand-in end points.
DE_LEVA_MALE = {
    ("vertex", "neck"): (6.94, 50.02), ("neck", "spine3"): (15.96, 50.66),
    ("spine3", "spine1"): (16.33, 45.02), ("spine1", "midhip"): (11.17, 61.15),
    **{k: v for s in ("l_", "r_") for k, v in {
        (s + "shoulder", s + "elbow"): (2.71, 57.72), (s + "elbow", s + "wrist"): (1.62, 45.74),
        (s + "wrist", s + "hand"): (0.61, 100.0), (s + "hip", s + "knee"): (14.16, 40.95),
        (s + "knee", s + "ankle"): (4.33, 44.59), (s + "ankle", s + "toe"): (1.37, 35.0),
    }.items()},
}


def test_com_weights_match_de_leva():
    """dc/dp_j (the COM is linear in the joints) equals the weight the published table gives."""
    expect = {n: 0.0 for n in NAMES + ["vertex", "midhip"]}
    for (prox, dist), (m, f) in DE_LEVA_MALE.items():
        expect[prox] += m / 100 * (1 - f / 100)
        expect[dist] += m / 100 * f / 100
    for hip in ("l_hip", "r_hip"):
        expect[hip] += 0.5 * expect["midhip"]
    p = np.zeros((len(NAMES), 3))
    top = np.zeros(3)
    base = B.segment_com(p, NAMES, head_top=top)
    assert np.allclose(base, 0.0)
    for n in NAMES:
        q = p.copy()
        q[IDX[n], 0] = 1.0
        assert np.isclose(B.segment_com(q, NAMES, head_top=top)[0], expect[n], atol=1e-12), n
    assert np.isclose(B.segment_com(p, NAMES, head_top=np.array([1.0, 0, 0]))[0], expect["vertex"])
    # without head_top, the vertex is extrapolated from neck→head
    q = p.copy()
    q[IDX["head"], 2] = 0.1
    assert np.isclose(B.segment_com(q, NAMES)[2],
                      expect["vertex"] * (1 + B.HEAD_TOP_FACTOR) * 0.1)


def test_com_single_segment_moves_by_its_mass():
    p, top = standing_pose()
    c0 = B.segment_com(p, NAMES, head_top=top)
    q = p.copy()
    # move the left hand joint by 1 m along x: only the hand segment's COM (fraction 1) moves
    q[IDX["l_hand"], 0] += 1.0
    c1 = B.segment_com(q, NAMES, head_top=top)
    assert np.isclose(c1[0] - c0[0], B.mass_fractions()["l_hand"])


# ------------------------------------------------------------------ support polygon and margin

def feet_pose(left_xy=(0.0, 0.1), right_xy=(0.0, -0.1), yaw_l=0.0, yaw_r=0.0, lift_l=0.0, lift_r=0.0):
    p, _ = standing_pose()
    for s, xy, yaw, lift in (("l_", left_xy, yaw_l, lift_l), ("r_", right_xy, yaw_r, lift_r)):
        d = np.array([np.cos(yaw), np.sin(yaw)])
        p[IDX[s + "ankle"]] = [xy[0], xy[1], ANKLE_H + lift]
        p[IDX[s + "toe"]] = [xy[0] + 0.15 * d[0], xy[1] + 0.15 * d[1], TOE_H + lift]
    return p


def polygon_of(p, **kw):
    return B.support_polygon(p, NAMES, foot_length=FOOT_LENGTH, foot_width=FOOT_WIDTH,
                             ankle_height=ANKLE_H, toe_height=TOE_H, **kw)


def test_two_flat_feet_give_the_rectangle():
    verts, count = polygon_of(feet_pose())
    assert count == 4
    hb = 0.2 * FOOT_LENGTH
    x0, x1 = -hb, -hb + FOOT_LENGTH
    y0, y1 = -0.1 - FOOT_WIDTH / 2, 0.1 + FOOT_WIDTH / 2
    expect = {(x0, y0), (x1, y0), (x1, y1), (x0, y1)}
    got = {tuple(np.round(v, 9)) for v in verts[:count]}
    assert got == {tuple(np.round(e, 9)) for e in expect}
    assert np.all(np.isnan(verts[count:]))
    # centre: margin = distance to the nearest edge (front/back half-length)
    centre = np.array([(x0 + x1) / 2, 0.0])
    assert np.isclose(B.com_margin(centre, (verts, count)), FOOT_LENGTH / 2)


def test_margin_sign_flips_when_com_leaves():
    verts, count = polygon_of(feet_pose())
    x_front = -0.2 * FOOT_LENGTH + FOOT_LENGTH
    xs = np.array([x_front - 0.05, x_front, x_front + 0.05])
    com = np.stack([xs, np.zeros(3), np.full(3, 1.0)], axis=-1)  # (N, 3): z ignored
    poly = (np.repeat(verts[None], 3, 0), np.repeat(count, 3))
    m = B.com_margin(com, poly)
    assert np.allclose(m, [0.05, 0.0, -0.05])
    # diagonal outside a corner: Euclidean distance to the corner
    corner = np.array([x_front, 0.1 + FOOT_WIDTH / 2])
    assert np.isclose(B.com_margin(corner + [0.03, 0.04], (verts, count)), -0.05)


def test_lifted_foot_does_not_count_and_flight_is_nan():
    p = feet_pose(lift_l=0.2)
    verts, count = polygon_of(p)
    assert count == 4
    assert np.all(verts[:count, 1] < 0.0)  # only the right foot's corners
    # COM between the feet is now outside
    assert B.com_margin(np.zeros(2), (verts, count)) < 0
    verts, count = polygon_of(feet_pose(lift_l=0.2, lift_r=0.2))
    assert count == 0
    assert np.isnan(B.com_margin(np.zeros(2), (verts, count)))


def test_heel_raised_keeps_toe_edge_only():
    p = feet_pose()
    for s in ("l_", "r_"):
        p[IDX[s + "ankle"], 2] += 0.1  # heels up, toes down
    verts, count = polygon_of(p)
    # both toe edges lie on one line x = toe: the hull degenerates to that segment
    assert count == 2
    assert np.allclose(verts[:count, 0], -0.2 * FOOT_LENGTH + FOOT_LENGTH)
    assert B.com_margin(np.zeros(2), (verts, count)) < 0
    p[IDX["l_toe"], 0] += 0.05  # left foot slightly ahead: a quadrilateral of toe corners
    p[IDX["l_ankle"], 0] += 0.05
    assert polygon_of(p)[1] == 4


def test_support_polygon_batches():
    p = np.stack([feet_pose(), feet_pose(lift_l=0.2), feet_pose(lift_l=0.3, lift_r=0.3)])
    verts, counts = polygon_of(p)
    assert verts.shape == (3, B.MAX_SUPPORT_VERTICES, 2)
    assert list(counts) == [4, 4, 0]


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
    st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
    st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi),
    st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8),
)
def test_hull_convex_ccw_and_inside_points_positive(lxy, rxy, yl, yr, w):
    verts, count = polygon_of(feet_pose(lxy, rxy, yl, yr))
    v = verts[:count]
    assert 3 <= count <= 8
    e = np.roll(v, -1, axis=0) - v
    e2 = np.roll(e, -1, axis=0)
    cross = e[:, 0] * e2[:, 1] - e[:, 1] * e2[:, 0]
    assert np.all(cross > 0)  # strictly convex, counter-clockwise
    # every contact corner lies in the hull
    for s in ("l_", "r_"):
        hc, tc = B.foot_contact_points(feet_pose(lxy, rxy, yl, yr), NAMES, s,
                                       foot_length=FOOT_LENGTH, foot_width=FOOT_WIDTH)
        for c in np.concatenate([hc, tc]):
            assert B.com_margin(c, (verts, count)) > -1e-9
    # a strict convex combination of the hull vertices is strictly inside
    wts = np.array(w[:count]) + 0.1
    inner = (wts[:, None] * v).sum(0) / wts.sum()
    assert B.com_margin(inner, (verts, count)) > 0
    # and a point pushed out past the farthest vertex is outside
    far = v[np.argmax(np.linalg.norm(v - inner, axis=1))]
    out = inner + 1.5 * (far - inner) + 1e-3 * (far - inner) / np.linalg.norm(far - inner)
    assert B.com_margin(out, (verts, count)) < 0


def test_degenerate_polygons_have_no_inside():
    verts = np.full((8, 2), np.nan)
    verts[:2] = [[0, 0], [1, 0]]
    assert np.isclose(B.com_margin(np.array([0.5, 0.2]), (verts, 2)), -0.2)
    assert np.isclose(B.com_margin(np.array([0.5, 0.0]), (verts, 2)), 0.0)
    assert np.isclose(B.com_margin(np.array([0.0, 0.3]), (verts, 1)), -0.3)


# ------------------------------------------------------------------ foot skate

def test_foot_skate_still_sliding_and_lifted():
    n = 5
    p = np.repeat(feet_pose()[None], n, 0)
    kw = dict(ankle_height=ANKLE_H, toe_height=TOE_H)
    assert np.all(B.foot_skate(p, NAMES, 0.03, **kw) == 0.0)
    slide = p.copy()
    step = np.array([0.003, 0.004, 0.0])  # 5 mm/frame
    for s in ("ankle", "toe"):
        slide[:, IDX["l_" + s]] += np.arange(n)[:, None] * step
    sk = B.foot_skate(slide, NAMES, 0.03, **kw)
    assert sk[0] == 0.0
    assert np.allclose(sk[1:], 0.005)
    lifted = slide.copy()
    for s in ("ankle", "toe"):
        lifted[:, IDX["l_" + s], 2] += 0.1
    assert np.all(B.foot_skate(lifted, NAMES, 0.03, **kw) == 0.0)
    # touching down: planted in one frame only → not counted
    touch = slide.copy()
    for s in ("ankle", "toe"):
        touch[:2, IDX["l_" + s], 2] += 0.1
    sk = B.foot_skate(touch, NAMES, 0.03, **kw)
    assert np.allclose(sk, [0, 0, 0, 0.005, 0.005])


def test_end_to_end_pipeline_on_synthetic_session():
    """The metrics compose: a standing pose gives a COM inside its feet, no skate, no flips."""
    n = 10
    p = np.repeat(feet_pose()[None], n, 0)
    com = B.segment_com(p, NAMES)
    poly = polygon_of(p)
    margin = B.com_margin(com, poly)
    assert np.all(margin > 0.05)
    sk = B.foot_skate(p, NAMES, 0.03, ankle_height=ANKLE_H, toe_height=TOE_H)
    flips = M.elbow_flips(p[:, IDX["l_shoulder"]], p[:, IDX["l_elbow"]], p[:, IDX["l_wrist"]])
    s = M.summarise({"com_margin": margin, "foot_skate": sk, "elbow_flips": flips,
                     "jerk": M.joint_jerk(p, 1 / 30)})
    assert s["com_inside_frac"] == 1.0 and s["foot_skate_max_mm"] == 0.0 and s["elbow_flips"] == 0
