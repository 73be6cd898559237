"""core.arm: chain, FK, Jacobian (against finite differences), manipulability, SR-inverse, URDF."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.core.arm import (
    JOINT_NAMES,
    arm_chain,
    arm_fk,
    arm_jacobian,
    arm_urdf,
    manipulability,
    segment_rotations,
    sr_inverse,
)
from toolpuppet.core.rotations import axis_rotation, rotation_log

ARM7 = Path(__file__).resolve().parents[1].parent / "shared" / "bench" / "arm7.urdf"
M = np.diag([1.0, -1.0, 1.0])


def _random_q(chain, n, seed):
    return np.random.default_rng(seed).uniform(chain.lower, chain.upper, (n, 7))


def test_chain_fields_and_limits():
    ch = arm_chain()
    assert ch.side == "right" and ch.axes.shape == (7, 3)
    assert (ch.upper_len, ch.fore_len, ch.hand_len) == (0.30, 0.27, 0.08)
    assert np.allclose(np.degrees(ch.lower), [-60, -30, -90, 0, -85, -70, -30])
    assert np.allclose(np.degrees(ch.upper), [170, 150, 90, 150, 85, 80, 20])
    assert ch.reach == pytest.approx(0.65)
    left = arm_chain("left")
    assert np.array_equal(left.axes, ch.axes * [-1.0, 1.0, -1.0])
    with pytest.raises(ValueError):
        arm_chain("middle")


def test_fk_at_zero_hangs_down():
    ch = arm_chain()
    fk = arm_fk(ch, np.zeros(7))
    assert np.allclose(fk.points[0], [[0, 0, 0], [0, 0, -0.30], [0, 0, -0.57], [0, 0, -0.65]])
    assert np.allclose(fk.tip_rot[0], np.eye(3))


def test_fk_flexion_forward_abduction_outward():
    ch = arm_chain()
    q = np.zeros(7)
    q[0] = math.pi / 2  # flexion: arm forward
    assert np.allclose(arm_fk(ch, q).points[0, 3], [0.65, 0, 0], atol=1e-12)
    q = np.zeros(7)
    q[1] = math.pi / 2  # abduction: right arm out to the right (-Y)
    assert np.allclose(arm_fk(ch, q).points[0, 3], [0, -0.65, 0], atol=1e-12)
    assert np.allclose(arm_fk(arm_chain("left"), q).points[0, 3], [0, 0.65, 0], atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_fk_matches_product_of_exponentials(side):
    ch = arm_chain(side)
    q = _random_q(ch, 20, 3)
    fk = arm_fk(ch, q)
    for k in range(len(q)):
        f = np.eye(3)
        p = np.zeros(3)
        for i in range(7):
            f = f @ axis_rotation(ch.axes[i], q[k, i])
            if i == 2:
                p = p + f @ [0, 0, -ch.upper_len]
            if i == 3:
                p = p + f @ [0, 0, -ch.fore_len]
        p = p + f @ [0, 0, -ch.hand_len]
        assert np.allclose(fk.points[k, 3], p) and np.allclose(fk.tip_rot[k], f)


def test_left_is_mirror_of_right():
    q = _random_q(arm_chain(), 50, 4)
    r, l = arm_fk(arm_chain("right"), q), arm_fk(arm_chain("left"), q)
    assert np.allclose(l.points, r.points * [1, -1, 1])
    assert np.allclose(l.tip_rot, M @ r.tip_rot @ M)


@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_against_finite_differences(side):
    ch = arm_chain(side)
    q = _random_q(ch, 25, 11 if side == "right" else 12)
    J = arm_jacobian(ch, q)
    assert J.shape == (25, 6, 7)
    h = 1e-6
    fk0 = arm_fk(ch, q)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        fp, fm = arm_fk(ch, q + dq), arm_fk(ch, q - dq)
        dp = (fp.points[:, 3] - fm.points[:, 3]) / (2 * h)
        # angular velocity: log(R(q+h) R(q-h)^T) / 2h in the shoulder frame
        dw = rotation_log(fp.tip_rot @ np.swapaxes(fm.tip_rot, 1, 2)) / (2 * h)
        assert np.allclose(J[:, :3, i], dp, atol=1e-7), i
        assert np.allclose(J[:, 3:, i], dw, atol=1e-7), i
    assert np.isfinite(fk0.points).all()


def test_jacobian_detects_a_wrong_column():
    """The finite-difference check can fail: a perturbed Jacobian does not pass it."""
    ch = arm_chain()
    q = _random_q(ch, 5, 2)
    J = arm_jacobian(ch, q)
    h = 1e-6
    dq = np.zeros(7)
    dq[3] = h
    dp = (arm_fk(ch, q + dq).points[:, 3] - arm_fk(ch, q - dq).points[:, 3]) / (2 * h)
    assert not np.allclose(J[:, :3, 2], dp, atol=1e-7)


def test_manipulability_and_singularity():
    ch = arm_chain()
    q = _random_q(ch, 10, 5)
    J = arm_jacobian(ch, q)
    w = manipulability(J)
    ref = np.sqrt(np.linalg.det(J @ np.swapaxes(J, 1, 2)))
    assert np.allclose(w, ref)
    straight = np.zeros((1, 7))  # arm straight, wrist straight: rank-deficient
    assert manipulability(arm_jacobian(ch, straight))[0] < 1e-9


def test_sr_inverse_limits():
    ch = arm_chain()
    J = arm_jacobian(ch, _random_q(ch, 8, 6))
    # lam -> 0: the right pseudo-inverse, J J* = I
    Js = sr_inverse(J, 1e-12)
    assert np.allclose(J @ Js, np.eye(6), atol=1e-6)
    assert np.allclose(Js, np.linalg.pinv(J), atol=1e-5)
    # definition and per-target damping
    lam = np.linspace(0.01, 0.1, 8)
    Js = sr_inverse(J, lam)
    ref = np.swapaxes(J, 1, 2) @ np.linalg.inv(J @ np.swapaxes(J, 1, 2) + lam[:, None, None] * np.eye(6))
    assert np.allclose(Js, ref)
    # bounded at a singularity
    Jsing = arm_jacobian(ch, np.zeros((1, 7)))
    assert np.isfinite(sr_inverse(Jsing, 1e-3)).all()


def test_segment_rotations_compose_to_hand():
    ch = arm_chain("left")
    q = _random_q(ch, 10, 7)
    s, e, w = segment_rotations(ch, q)
    assert np.allclose(s @ e @ w, arm_fk(ch, q).tip_rot)


def _joints(text):
    root = ET.fromstring(text)
    out = {}
    for j in root.findall("joint"):
        o = j.find("origin").get("xyz")
        ax = j.find("axis")
        lim = j.find("limit")
        out[j.get("name")] = (
            j.get("type"),
            j.find("parent").get("link"),
            j.find("child").get("link"),
            tuple(float(v) for v in o.split()),
            None if ax is None else tuple(float(v) for v in ax.get("xyz").split()),
            None if lim is None else (float(lim.get("lower")), float(lim.get("upper"))),
        )
    return out, [link.get("name") for link in root.findall("link")]


def test_urdf_matches_arm7():
    ours, links = _joints(arm_urdf(arm_chain()))
    assert list(ours)[:7] == list(JOINT_NAMES)
    if not ARM7.exists():
        pytest.skip(f"{ARM7} not present")
    ref, ref_links = _joints(ARM7.read_text())
    assert links == ref_links
    assert ours == ref


def test_urdf_left_axes_and_lengths():
    ch = arm_chain("left", 0.32, 0.25, 0.09)
    joints, _ = _joints(arm_urdf(ch))
    assert joints["elbow_flexion"][3] == (0.0, 0.0, -0.32)
    assert joints["wrist_pronation"][3] == (0.0, 0.0, -0.25)
    assert joints["hand_tip_joint"][3] == (0.0, 0.0, -0.09)
    assert joints["shoulder_abduction"][4] == (1.0, 0.0, 0.0)
    assert joints["shoulder_rotation"][4] == (0.0, 0.0, -1.0)


def test_urdf_loads_in_pinocchio_and_agrees():
    pin = pytest.importorskip("pinocchio")
    ch = arm_chain()
    model = pin.buildModelFromXML(arm_urdf(ch))
    data = model.createData()
    fid = model.getFrameId("hand_tip")
    q = _random_q(ch, 5, 8)
    fk = arm_fk(ch, q)
    for k in range(5):
        pin.framesForwardKinematics(model, data, q[k])
        assert np.allclose(data.oMf[fid].translation, fk.points[k, 3])
        assert np.allclose(data.oMf[fid].rotation, fk.tip_rot[k])
