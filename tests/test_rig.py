"""Rig kinematics (core.rig): FK, Jacobian against finite differences, IK, counts, rig files."""

import math

import numpy as np
import pytest

from toolpuppet.core.errors import ConfigError
from toolpuppet.core.motions import MOTIONS
from toolpuppet.core.rig import (counts_to_joints, joints_to_counts, rig_fk, rig_fk_matrix, rig_ik, rig_jacobian,
                                 rotation_log, within_limits)
from toolpuppet.core.rotations import quat_angle
from toolpuppet.drivers.rigs import RIGS_DIR, load_rig, rig_from_text, rig_names

RIGS = ["drill_rail", "measuring_arm6"]


def random_q(rig, rng, n=None):
    shape = (rig.n,) if n is None else (n, rig.n)
    return rng.uniform(rig.lower, rig.upper, size=shape)


def test_shipped_rigs_load():
    assert set(RIGS) <= set(rig_names())
    rail, _, _ = load_rig("drill-rail")
    assert [j.kind for j in rail.joints] == ["prismatic"] * 3 + ["revolute"] and rail.nodes == (1, 2, 3, 4)
    arm, _, _ = load_rig("measuring_arm6")
    assert arm.n == 6 and all(j.kind == "revolute" for j in arm.joints)


def test_rail_fk_by_hand():
    rail, _, _ = load_rig("drill_rail")
    p, q = rig_fk(rail, [0.5, 0.1, 0.2, math.radians(30)])
    # base (0.30, -0.12, 0.60) + lift z + traverse y + feed x; yaw 30° about z
    assert np.allclose(p, [0.50, -0.02, 1.10])
    assert np.degrees(quat_angle(q, [0, 0, math.sin(math.radians(15)), math.cos(math.radians(15))])) < 1e-9


def test_arm_fk_straight_up():
    arm, _, _ = load_rig("measuring_arm6")
    p, R = rig_fk_matrix(arm, np.zeros(6))
    assert np.allclose(p, [0.35, -0.75, 0.75 + 0.10 + 0.12 + 0.45 + 0.20 + 0.22 + 0.08 + 0.06])
    assert np.allclose(R[:, 0], [0, 0, 1])          # the tool's +x leaves the flange along its z


@pytest.mark.parametrize("name", RIGS)
def test_fk_batched_equals_single(name):
    rig, _, _ = load_rig(name)
    rng = np.random.default_rng(1)
    q = random_q(rig, rng, 7)
    P, Q = rig_fk(rig, q)
    for k in range(7):
        p, qq = rig_fk(rig, q[k])
        assert np.allclose(P[k], p) and np.allclose(Q[k], qq)


@pytest.mark.parametrize("name", RIGS)
def test_jacobian_matches_finite_differences(name):
    rig, _, _ = load_rig(name)
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(10):
        q = random_q(rig, rng)
        J = rig_jacobian(rig, q)
        for j in range(rig.n):
            dq = np.zeros(rig.n)
            dq[j] = h
            pa, Ra = rig_fk_matrix(rig, q + dq)
            pb, Rb = rig_fk_matrix(rig, q - dq)
            assert np.allclose((pa - pb) / (2 * h), J[:3, j], atol=1e-7), (name, j)
            w = rotation_log(Ra @ Rb.T) / (2 * h)
            assert np.allclose(w, J[3:, j], atol=1e-7), (name, j)
    # batched Jacobian agrees with the per-frame one
    q = random_q(rig, rng, 5)
    assert np.allclose(rig_jacobian(rig, q)[3], rig_jacobian(rig, q[3]))


@pytest.mark.parametrize("name", RIGS)
def test_ik_round_trip(name):
    rig, _, _ = load_rig(name)
    rng = np.random.default_rng(3)
    q_true = random_q(rig, rng, 40) * 0.3 + rig.seed * 0.7      # around the seed, inside the limits
    # away from singular configurations (the arm's wrist straight: roll axes aligned)
    q_true = q_true[np.linalg.svd(rig_jacobian(rig, q_true), compute_uv=False)[:, -1] > 0.05][:20]
    assert len(q_true) >= 10
    p, qt = rig_fk(rig, q_true)
    # warm-started (as the emulator uses it): from a neighbour 0.1 rad / 0.1 m per joint away
    q0 = np.clip(q_true + rng.normal(0.0, 0.1, q_true.shape), rig.lower, rig.upper)
    q, res = rig_ik(rig, p, qt, q0, iters=200)
    assert np.all(res[:, 0] < 1e-6)
    p2, qt2 = rig_fk(rig, q)
    assert np.max(np.linalg.norm(p2 - p, axis=-1)) < 1e-6
    assert np.max(quat_angle(qt2, qt)) < 1e-6
    assert np.all(within_limits(rig, q))


@pytest.mark.parametrize("name,motion", [("drill_rail", "drill_push"), ("measuring_arm6", "drill_push"),
                                         ("measuring_arm6", "hammer_strikes")])
def test_ik_follows_motion(name, motion):
    from toolpuppet.app.emulate_can import joint_trajectory
    rig, _, _ = load_rig(name)
    m = MOTIONS[motion]
    t, q, period = joint_trajectory(rig, m, rate=50)
    p, qt = rig_fk(rig, q)
    pm, qm = m(t)
    assert np.max(np.linalg.norm(p - pm, axis=-1)) < 1e-5
    assert np.degrees(np.max(quat_angle(qt, qm))) < 1e-3
    assert np.degrees(np.max(np.abs(np.diff(q, axis=0)))) < 10      # no branch flips


@pytest.mark.parametrize("name", RIGS)
def test_counts_round_trip_and_wrap(name):
    rig, _, _ = load_rig(name)
    rng = np.random.default_rng(5)
    q = random_q(rig, rng, 50)
    c = joints_to_counts(rig, q)
    assert np.all((c >= 0) & (c < np.array([j.range for j in rig.joints])))
    back = counts_to_joints(rig, c)
    step = np.array([1.0 / j.scale for j in rig.joints])
    assert np.all(np.abs(back - q) <= 0.5 * step + 1e-12)
    # the home pose reads the zero counts
    assert np.array_equal(joints_to_counts(rig, rig.home), [j.zero for j in rig.joints])


def test_direction_and_rollover():
    rail, _, _ = load_rig("drill_rail")
    # traverse has direction -1: counts below zero mean +y
    c = np.array([1_000_000, 2_000_000 - 1000, 500_000, 100])
    assert np.allclose(counts_to_joints(rail, c), [0, 0.001, 0, 0])
    # the swivel (single turn, 16384) reading 16383 is one step below zero=100 - ... rolls over the short way
    c = np.array([1_000_000, 2_000_000, 500_000, 16384 - 50])
    assert np.isclose(counts_to_joints(rail, c)[3], -150 * 2 * math.pi / 16384)


RAIL_TEXT = (RIGS_DIR / "drill_rail.toml").read_text()


@pytest.mark.parametrize("edit,key,reason", [
    (("type = \"prismatic\"", "type = \"linear\"", 1), "joint[0].type", "not one of"),
    (("node = 2", "node = 1", 1), "joint[1].node", "used by joint[0]"),
    (("direction = -1", "direction = 2", 1), "joint[1].direction", "must be 1 or -1"),
    (("limits = [0.0, 0.80]", "limits = [0.8, 0.0]", 1), "joint[0].limits", "max > min"),
    (("limits_deg = [-90.0, 90.0]", "limits = [-1.0, 1.0]", 1), "joint[3].limits", "limits_deg"),
    (("zero = 100\n", "zero = 20000\n", 1), "joint[3].zero", "outside the encoder's range"),
    (("mode = \"sync\"", "mode = \"polled\"", 1), "can.mode", "not one of"),
    (("resolution = 1000000 ", "resolution = \"fine\" ", 1), "joint[0].resolution", "finite number"),
    (("schema = 1", "schema = 1\nspeed = 3", 1), "speed", "unknown key"),
    (("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, 0.0]", 1), "joint[0].axis", "zero vector"),
    (("resolution = 16384 ", "resolution = 32768 ", 1), "joint[3].range", "does not fit"),
])
def test_rig_errors_name_file_key_reason(edit, key, reason):
    old, new, count = edit
    assert old in RAIL_TEXT, old
    with pytest.raises(ConfigError) as ei:
        rig_from_text(RAIL_TEXT.replace(old, new, count), "rail.toml")
    e = ei.value
    assert e.file == "rail.toml" and e.key == key and reason in e.reason, str(e)


def test_rig_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="no rig named 'nosuch'"):
        load_rig("nosuch")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(ConfigError) as ei:
        load_rig(bad)
    assert ei.value.file == str(bad) and "not valid TOML" in ei.value.reason
    with pytest.raises(ConfigError, match="joint: missing required key"):
        rig_from_text("schema = 1\nname = 'x'\n", "x.toml")


@pytest.mark.parametrize("name", RIGS)
def test_kernel_equals_batched_functions(name):
    from toolpuppet.core.rig import RigKernel
    rig, _, _ = load_rig(name)
    k = RigKernel(rig)
    rng = np.random.default_rng(11)
    q = random_q(rig, rng, 30)
    P, Q = rig_fk(rig, q)
    C = joints_to_counts(rig, q)
    for i in range(30):
        p, qq = k.fk(list(q[i]))
        assert np.allclose(p, P[i], atol=1e-12) and np.allclose(qq, Q[i], atol=1e-12)
        assert np.allclose(k.counts_to_joints([int(c) for c in C[i]]), counts_to_joints(rig, C[i]), atol=1e-12)
        assert k.within_limits(list(q[i]))
    far = rig.upper + 0.2 * (rig.upper - rig.lower)
    assert not k.within_limits(list(far)) and not within_limits(rig, far, 0.05)
