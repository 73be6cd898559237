"""Tests for toolpuppet.core.metrics."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.core import metrics as M
from toolpuppet.core.rotations import axis_rotation, matrix_to_quat, quat_from_axis_angle, quat_mul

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
    f = M.mass_fractions()
    assert np.isclose(sum(f.values()), 1.0, atol=1e-12)
    assert all(v > 0 for v in f.values())
    assert len(f) == 4 + 2 * 6


def test_standing_com_on_symmetry_plane_and_plausible_height():
    p, top = standing_pose()
    com = M.segment_com(p[None], NAMES, head_top=top)
    assert com.shape == (1, 3)
    assert abs(com[0, 1]) < 1e-12
    assert 0.53 < com[0, 2] / H < 0.58
    # between the heel line and the toes
    assert -0.05 < com[0, 0] < 0.15
    # the default vertex estimate is also plausible
    com_default = M.segment_com(p, NAMES)
    assert 0.53 < com_default[2] / H < 0.58


def test_com_scales_with_stature():
    p1, t1 = standing_pose(1.60)
    k = 1.90 / 1.60
    c1 = M.segment_com(p1, NAMES, head_top=t1)
    c2 = M.segment_com(k * p1, NAMES, head_top=k * t1)
    assert np.allclose(c2, k * c1)


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.lists(finite, min_size=3 * len(NAMES) * 2, max_size=3 * len(NAMES) * 2),
       st.tuples(finite, finite, finite))
def test_com_mirror_and_translation_equivariant(vals, shift):
    p = np.array(vals).reshape(2, len(NAMES), 3)
    c = M.segment_com(p, NAMES)
    cm = M.segment_com(mirror(p), NAMES)
    assert np.allclose(cm, c * [1, -1, 1], atol=1e-12)
    ct = M.segment_com(p + np.array(shift), NAMES)
    assert np.allclose(ct, c + np.array(shift), atol=1e-12)
    # a mirror-symmetric configuration has its COM on the plane y = 0
    sym = 0.5 * (p + mirror(p))
    assert np.allclose(M.segment_com(sym, NAMES)[:, 1], 0.0, atol=1e-12)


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
    base = M.segment_com(p, NAMES, head_top=top)
    assert np.allclose(base, 0.0)
    for n in NAMES:
        q = p.copy()
        q[IDX[n], 0] = 1.0
        assert np.isclose(M.segment_com(q, NAMES, head_top=top)[0], expect[n], atol=1e-12), n
    assert np.isclose(M.segment_com(p, NAMES, head_top=np.array([1.0, 0, 0]))[0], expect["vertex"])
    # without head_top, the vertex is extrapolated from neck→head
    q = p.copy()
    q[IDX["head"], 2] = 0.1
    assert np.isclose(M.segment_com(q, NAMES)[2],
                      expect["vertex"] * (1 + M.HEAD_TOP_FACTOR) * 0.1)


def test_com_single_segment_moves_by_its_mass():
    p, top = standing_pose()
    c0 = M.segment_com(p, NAMES, head_top=top)
    q = p.copy()
    # move the left hand joint by 1 m along x: only the hand segment's COM (fraction 1) moves
    q[IDX["l_hand"], 0] += 1.0
    c1 = M.segment_com(q, NAMES, head_top=top)
    assert np.isclose(c1[0] - c0[0], M.mass_fractions()["l_hand"])


# ------------------------------------------------------------------ support polygon and margin

def feet_pose(left_xy=(0.0, 0.1), right_xy=(0.0, -0.1), yaw_l=0.0, yaw_r=0.0, lift_l=0.0, lift_r=0.0):
    p, _ = standing_pose()
    for s, xy, yaw, lift in (("l_", left_xy, yaw_l, lift_l), ("r_", right_xy, yaw_r, lift_r)):
        d = np.array([np.cos(yaw), np.sin(yaw)])
        p[IDX[s + "ankle"]] = [xy[0], xy[1], ANKLE_H + lift]
        p[IDX[s + "toe"]] = [xy[0] + 0.15 * d[0], xy[1] + 0.15 * d[1], TOE_H + lift]
    return p


def polygon_of(p, **kw):
    return M.support_polygon(p, NAMES, foot_length=FOOT_LENGTH, foot_width=FOOT_WIDTH,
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
    assert np.isclose(M.com_margin(centre, (verts, count)), FOOT_LENGTH / 2)


def test_margin_sign_flips_when_com_leaves():
    verts, count = polygon_of(feet_pose())
    x_front = -0.2 * FOOT_LENGTH + FOOT_LENGTH
    xs = np.array([x_front - 0.05, x_front, x_front + 0.05])
    com = np.stack([xs, np.zeros(3), np.full(3, 1.0)], axis=-1)  # (N, 3): z ignored
    poly = (np.repeat(verts[None], 3, 0), np.repeat(count, 3))
    m = M.com_margin(com, poly)
    assert np.allclose(m, [0.05, 0.0, -0.05])
    # diagonal outside a corner: Euclidean distance to the corner
    corner = np.array([x_front, 0.1 + FOOT_WIDTH / 2])
    assert np.isclose(M.com_margin(corner + [0.03, 0.04], (verts, count)), -0.05)


def test_lifted_foot_does_not_count_and_flight_is_nan():
    p = feet_pose(lift_l=0.2)
    verts, count = polygon_of(p)
    assert count == 4
    assert np.all(verts[:count, 1] < 0.0)  # only the right foot's corners
    # COM between the feet is now outside
    assert M.com_margin(np.zeros(2), (verts, count)) < 0
    verts, count = polygon_of(feet_pose(lift_l=0.2, lift_r=0.2))
    assert count == 0
    assert np.isnan(M.com_margin(np.zeros(2), (verts, count)))


def test_heel_raised_keeps_toe_edge_only():
    p = feet_pose()
    for s in ("l_", "r_"):
        p[IDX[s + "ankle"], 2] += 0.1  # heels up, toes down
    verts, count = polygon_of(p)
    # both toe edges lie on one line x = toe: the hull degenerates to that segment
    assert count == 2
    assert np.allclose(verts[:count, 0], -0.2 * FOOT_LENGTH + FOOT_LENGTH)
    assert M.com_margin(np.zeros(2), (verts, count)) < 0
    p[IDX["l_toe"], 0] += 0.05  # left foot slightly ahead: a quadrilateral of toe corners
    p[IDX["l_ankle"], 0] += 0.05
    assert polygon_of(p)[1] == 4


def test_support_polygon_batches():
    p = np.stack([feet_pose(), feet_pose(lift_l=0.2), feet_pose(lift_l=0.3, lift_r=0.3)])
    verts, counts = polygon_of(p)
    assert verts.shape == (3, M.MAX_SUPPORT_VERTICES, 2)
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
        hc, tc = M.foot_contact_points(feet_pose(lxy, rxy, yl, yr), NAMES, s,
                                       foot_length=FOOT_LENGTH, foot_width=FOOT_WIDTH)
        for c in np.concatenate([hc, tc]):
            assert M.com_margin(c, (verts, count)) > -1e-9
    # a strict convex combination of the hull vertices is strictly inside
    wts = np.array(w[:count]) + 0.1
    inner = (wts[:, None] * v).sum(0) / wts.sum()
    assert M.com_margin(inner, (verts, count)) > 0
    # and a point pushed out past the farthest vertex is outside
    far = v[np.argmax(np.linalg.norm(v - inner, axis=1))]
    out = inner + 1.5 * (far - inner) + 1e-3 * (far - inner) / np.linalg.norm(far - inner)
    assert M.com_margin(out, (verts, count)) < 0


def test_degenerate_polygons_have_no_inside():
    verts = np.full((8, 2), np.nan)
    verts[:2] = [[0, 0], [1, 0]]
    assert np.isclose(M.com_margin(np.array([0.5, 0.2]), (verts, 2)), -0.2)
    assert np.isclose(M.com_margin(np.array([0.5, 0.0]), (verts, 2)), 0.0)
    assert np.isclose(M.com_margin(np.array([0.0, 0.3]), (verts, 1)), -0.3)


# ------------------------------------------------------------------ foot skate

def test_foot_skate_still_sliding_and_lifted():
    n = 5
    p = np.repeat(feet_pose()[None], n, 0)
    kw = dict(ankle_height=ANKLE_H, toe_height=TOE_H)
    assert np.all(M.foot_skate(p, NAMES, 0.03, **kw) == 0.0)
    slide = p.copy()
    step = np.array([0.003, 0.004, 0.0])  # 5 mm/frame
    for s in ("ankle", "toe"):
        slide[:, IDX["l_" + s]] += np.arange(n)[:, None] * step
    sk = M.foot_skate(slide, NAMES, 0.03, **kw)
    assert sk[0] == 0.0
    assert np.allclose(sk[1:], 0.005)
    lifted = slide.copy()
    for s in ("ankle", "toe"):
        lifted[:, IDX["l_" + s], 2] += 0.1
    assert np.all(M.foot_skate(lifted, NAMES, 0.03, **kw) == 0.0)
    # touching down: planted in one frame only → not counted
    touch = slide.copy()
    for s in ("ankle", "toe"):
        touch[:2, IDX["l_" + s], 2] += 0.1
    sk = M.foot_skate(touch, NAMES, 0.03, **kw)
    assert np.allclose(sk, [0, 0, 0, 0.005, 0.005])


# ------------------------------------------------------------------ jerk and pops

@settings(max_examples=50, deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2),
       st.sampled_from([1 / 30, 1 / 60, 0.01]))
def test_jerk_zero_for_quadratic_exact_for_cubic(c0, c1, c2, c3, dt):
    t = np.arange(12) * dt
    quad = c0 + c1 * t + c2 * t**2
    pos = np.zeros((12, 2, 3))
    pos[:, 1, 0] = quad
    assert np.allclose(M.joint_jerk(pos, dt), 0.0, atol=1e-6)
    cubic = quad + c3 * t**3
    pos[:, 1, 0] = cubic
    pos[:, 0, 2] = 0.5 * cubic
    j = M.joint_jerk(pos, dt)
    assert np.all(j[:3] == 0.0)
    assert np.allclose(j[3:], 6 * abs(c3), rtol=1e-6, atol=1e-5)
    ang = np.stack([quad, cubic], axis=-1)  # (N, K) angles
    assert np.allclose(M.joint_jerk(ang, dt)[3:], 6 * abs(c3), rtol=1e-6, atol=1e-5)


def test_max_joint_step_world_and_local():
    n, jn = 4, 3
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, jn, 1))
    z = np.array([0.0, 0.0, 1.0])
    q[2:, 0] = quat_from_axis_angle(z, 0.3)  # root turns at frame 2
    q[2:, 1] = quat_from_axis_angle(z, 0.3)  # child follows: no local change
    q[2:, 2] = quat_from_axis_angle(z, -0.3)  # leaf counter-turns: world 0.3, local 0.6
    q[3, 2] = quat_from_axis_angle(z, -0.5)  # leaf pops at frame 3 (world and local 0.2)
    assert np.allclose(M.max_joint_step(q), [0, 0, 0.3, 0.2])
    parents = [-1, 0, 1]
    ql = M.local_rotations(q, parents)
    assert np.allclose(ql[3, 1], [0, 0, 0, 1], atol=1e-12)
    assert np.allclose(M.max_joint_step(q, parents), [0, 0, 0.6, 0.2])
    # sign flip q → −q is not a step
    q2 = q.copy()
    q2[1] *= -1
    assert np.allclose(M.max_joint_step(q2), M.max_joint_step(q))


# ------------------------------------------------------------------ elbow flips

def arm(swivel: np.ndarray, bend: float = 0.6):
    """Shoulder at the origin, wrist on −z, elbow swivelled by `swivel` (rad) about the axis."""
    n = len(swivel)
    s = np.zeros((n, 3))
    w = np.tile([0.0, 0.0, -0.5], (n, 1))
    off = bend * 0.3 * np.stack([np.cos(swivel), np.sin(swivel), np.zeros(n)], -1)
    e = np.array([0.0, 0.0, -0.25]) + off
    return s, e, w


def test_elbow_flip_detected_for_swivel_jump():
    sw = np.array([0.0, 0.05, 0.1, 0.1 + np.pi * 0.9, 0.1 + np.pi * 0.9])
    flips = M.elbow_flips(*arm(sw), threshold_deg=45.0)
    assert list(flips) == [False, False, False, True, False]
    step = M.elbow_swivel_step(*arm(sw))
    # the axis shoulder→wrist is −z, so a turn counter-clockwise about +z is a negative swivel
    assert np.isnan(step[0])
    assert np.allclose(step[1:], -np.diff(sw))


def test_smooth_sweep_is_not_a_flip():
    sw = np.linspace(0.0, 2 * np.pi, 100)  # full revolution in 3.6° steps
    assert not M.elbow_flips(*arm(sw), threshold_deg=10.0).any()


def test_straight_arm_is_not_a_flip():
    sw = np.array([0.0, np.pi, 0.0, np.pi])
    s, e, w = arm(sw, bend=1e-3)  # nearly straight: swivel direction is noise
    assert not M.elbow_flips(s, e, w).any()
    assert np.all(np.isnan(M.elbow_swivel_step(s, e, w)))


def test_rigid_arm_rotation_is_not_a_swivel():
    rng = np.random.default_rng(3)
    s, e, w = arm(np.full(20, 0.4))
    angles = np.linspace(0, 1.5, 20)
    r = axis_rotation(np.array([1.0, 0.0, 0.0]), angles)  # swing the whole arm forward
    e2 = np.einsum("nij,nj->ni", r, e)
    w2 = np.einsum("nij,nj->ni", r, w)
    step = M.elbow_swivel_step(s + 0 * rng.normal(size=s.shape), e2, w2)
    assert np.allclose(step[1:], 0.0, atol=1e-9)
    # batches over two arms: (N, 2, 3)
    s2 = np.stack([s, s], 1)
    assert M.elbow_flips(s2, np.stack([e2, e2], 1), np.stack([w2, w2], 1)).shape == (20, 2)


# ------------------------------------------------------------------ limits and hand errors

def test_joint_limit_violations():
    lo = np.array([-1.0, 0.0, np.nan])
    hi = np.array([1.0, 2.0, np.nan])
    q = np.array([[0.0, 1.0, 50.0], [1.2, -0.3, -9.0], [1.0 + 1e-12, 2.0, 0.0], [-1.5, 2.5, 0.0]])
    count, excess = M.joint_limit_violations(q, lo, hi)
    assert list(count) == [0, 2, 0, 2]
    assert np.allclose(excess, [0.0, 0.3, 1e-12, 0.5])


def test_hand_errors_exact():
    p = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    t = np.array([[0.3, 0.4, 0.0], [1.0, 1.0, 1.0]])
    axis = np.array([0.0, 0.6, 0.8])
    qa = quat_from_axis_angle(axis, np.array([0.1, 1.0]))
    qb = quat_from_axis_angle(axis, np.array([0.4, 1.0]))
    pe, ae = M.hand_errors(p, qa, t, -qb)  # −q is the same orientation
    assert np.allclose(pe, [0.5, 0.0])
    assert np.allclose(ae, [0.3, 0.0], atol=1e-7)


# ------------------------------------------------------------------ trunk

def rot(axis, deg):
    return quat_from_axis_angle(np.asarray(axis, float), np.deg2rad(deg))


def trunk_rotations(q_pelvis, q_chest):
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(NAMES), 1))
    q[IDX["pelvis"]] = q_pelvis
    q[IDX["spine3"]] = q_chest
    return q


def test_trunk_angles_known_rotations():
    I = np.array([0.0, 0.0, 0.0, 1.0])
    cases = [
        (rot([0, 1, 0], 30), [30, 0, 0]),  # forward bend (chest tips toward +X)
        (rot([0, 1, 0], -20), [-20, 0, 0]),  # extension
        (rot([1, 0, 0], -15), [0, 15, 0]),  # side bend to the left (+Y)
        (rot([0, 0, 1], 40), [0, 0, 40]),  # twist to the left
    ]
    for qc, expect in cases:
        a = M.trunk_angles(trunk_rotations(I, qc), NAMES)
        assert np.allclose(a["chest_pelvis"], expect, atol=1e-9)
        assert np.allclose(a["chest_world"], expect, atol=1e-9)
        assert np.allclose(a["pelvis_world"], 0.0, atol=1e-9)
    # up axis of a forward-bent chest really points forward
    from toolpuppet.core.rotations import quat_rotate
    assert quat_rotate(rot([0, 1, 0], 30), np.array([0, 0, 1.0]))[0] > 0
    # pelvis turned 90° left and tilted, chest bent 25° on top: the relative angles see only the bend
    qp = quat_mul(rot([0, 0, 1], 90), rot([0, 1, 0], 10))
    qc = quat_mul(qp, rot([0, 1, 0], 25))
    a = M.trunk_angles(trunk_rotations(qp, qc)[None], NAMES)
    assert np.allclose(a["chest_pelvis"], [[25, 0, 0]], atol=1e-9)
    assert np.allclose(a["pelvis_world"], [[10, 0, 90]], atol=1e-9)
    assert np.allclose(a["chest_world"], [[35, 0, 90]], atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.floats(-170, 170), st.floats(-85, 85), st.floats(-170, 170))
def test_trunk_euler_round_trip(flex, lat, axial):
    ry = axis_rotation(np.array([0, 1.0, 0]), np.deg2rad(flex))
    rx = axis_rotation(np.array([1.0, 0, 0]), np.deg2rad(-lat))
    rz = axis_rotation(np.array([0, 0, 1.0]), np.deg2rad(axial))
    got = M.trunk_euler_deg(matrix_to_quat(ry @ rx @ rz))
    assert np.allclose(got, [flex, lat, axial], atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.floats(-85, 85), st.floats(-170, 170), st.floats(-170, 170))
def test_trunk_euler_heading_first_round_trip(flex, lat, axial):
    ry = axis_rotation(np.array([0, 1.0, 0]), np.deg2rad(flex))
    rx = axis_rotation(np.array([1.0, 0, 0]), np.deg2rad(-lat))
    rz = axis_rotation(np.array([0, 0, 1.0]), np.deg2rad(axial))
    got = M.trunk_euler_deg(matrix_to_quat(rz @ ry @ rx), "heading_first")
    assert np.allclose(got, [flex, lat, axial], atol=1e-6)


def test_trunk_rest_offset():
    rest = np.tile([0.0, 0.0, 0.0, 1.0], (len(NAMES), 1))
    rest[IDX["spine3"]] = rot([1, 0, 0], 90)  # a rig whose chest bone is not world-aligned at rest
    q = rest.copy()
    q[IDX["spine3"]] = quat_mul(rot([0, 1, 0], 20), rest[IDX["spine3"]])
    a = M.trunk_angles(q, NAMES, rest=rest)
    assert np.allclose(a["chest_pelvis"], [20, 0, 0], atol=1e-9)


def test_trunk_out_of_range():
    a = np.array([[0, 0, 0], [80, 35, -45], [100, 0, 0], [-30, -40, 50]], float)
    assert np.allclose(M.trunk_out_of_range_deg(a), [0, 0, 20, 5])
    assert set(M.TRUNK_RANGE_DEG) == set(M.TRUNK_COMPONENTS)


# ------------------------------------------------------------------ summary and table

def test_summarise_and_format_table():
    n = 100
    rng = np.random.default_rng(0)
    metrics = {
        "hand_pos_err": np.linspace(0, 0.01, n),
        "hand_ang_err": np.full((n, 2), np.deg2rad(2.0)),
        "limit_count": np.r_[np.zeros(n - 2), 1, 2],
        "limit_excess": np.r_[np.zeros(n - 1), np.deg2rad(3.0)],
        "com_margin": np.r_[np.full(n - 10, 0.05), np.full(5, -0.02), np.full(5, np.nan)],
        "foot_skate": np.r_[0.0, np.full(n - 1, 0.002)],
        "jerk": rng.uniform(0, 1, n),
        "elbow_flips": np.r_[np.zeros(n - 3, bool), True, True, False],
        "max_joint_step": np.full(n, np.deg2rad(4.0)),
        "trunk_out_of_range_deg": np.r_[np.zeros(n - 1), 7.5],
        "invalid": np.r_[np.zeros(n - 1, bool), True],
    }
    metrics["hand_pos_err"][10] = np.nan  # an invalid frame
    s = M.summarise(metrics)
    assert list(s) == list(M.SUMMARY_FIELDS)
    assert np.isclose(s["hand_pos_err_max_mm"], 10.0)
    assert np.isclose(s["hand_ang_err_p95_deg"], 2.0)
    assert s["limit_violations"] == 3
    assert np.isclose(s["limit_excess_max_deg"], 3.0)
    assert np.isclose(s["com_margin_min_mm"], -20.0)
    assert np.isclose(s["com_inside_frac"], 0.9)
    assert np.isclose(s["foot_skate_max_mm"], 2.0)
    assert s["elbow_flips"] == 2
    assert np.isclose(s["max_joint_step_deg"], 4.0)
    assert s["trunk_out_of_range_max_deg"] == 7.5
    assert s["invalid_frames"] == 2
    assert s["frames"] == n
    assert 0.9 < s["jerk_p95"] < 1.0

    empty = M.summarise({})
    assert list(empty) == list(M.SUMMARY_FIELDS) and np.isnan(empty["hand_pos_err_max_mm"])

    s2 = dict(s, hand_pos_err_max_mm=123.456)
    table = M.format_table({"blend+IK": s, "IK-only": s2})
    lines = table.splitlines()
    assert "blend+IK" in lines[0] and "IK-only" in lines[0]
    assert lines[0].index("blend+IK") < lines[0].index("IK-only")
    assert len(lines) == 2 + len(M.SUMMARY_FIELDS)
    row = next(line for line in lines if line.startswith("hand position error, max"))
    assert "mm" in row and row.rstrip().endswith("123.46") and "10.00" in row
    # right-aligned columns: every data line has the same length as the header
    assert len({len(line) for line in lines[2:] if not line.endswith("-")} | {len(lines[0])}) == 1
    assert "-" in M.format_table({"a": {"hand_pos_err_max_mm": float("nan")}}).splitlines()[-1]


def test_end_to_end_pipeline_on_synthetic_session():
    """The metrics compose: a standing pose gives a COM inside its feet, no skate, no flips."""
    n = 10
    p = np.repeat(feet_pose()[None], n, 0)
    com = M.segment_com(p, NAMES)
    poly = polygon_of(p)
    margin = M.com_margin(com, poly)
    assert np.all(margin > 0.05)
    sk = M.foot_skate(p, NAMES, 0.03, ankle_height=ANKLE_H, toe_height=TOE_H)
    flips = M.elbow_flips(p[:, IDX["l_shoulder"]], p[:, IDX["l_elbow"]], p[:, IDX["l_wrist"]])
    s = M.summarise({"com_margin": margin, "foot_skate": sk, "elbow_flips": flips,
                     "jerk": M.joint_jerk(p, 1 / 30)})
    assert s["com_inside_frac"] == 1.0 and s["foot_skate_max_mm"] == 0.0 and s["elbow_flips"] == 0
