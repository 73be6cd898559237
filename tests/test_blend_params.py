"""Blend parameters (core.blend_params): the swing's signed arc knows which side of the target the
swing is on, so the bat's follow-through turns the body on toward the target (issue 13's fault: the
patent's unsigned L animated it as a second wind-up)."""

import math

import numpy as np
import pytest

from toolpuppet.app.profiles import load_profile
from toolpuppet.core.animator import Animator
from toolpuppet.core.blend_params import BlendParam, blend_parameter_components
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.motions import motion
from toolpuppet.core.posture_measure import measure_posture, roles_of
from toolpuppet.core.rotations import ArrayOps, FloatOps

TARGET = (0.8, 0.1, 1.0)
CENTRE = np.array([0.05, -0.05, 0.0])


def arc(points, axis=(0, 0, 1.0), xp=ArrayOps):
    bp = BlendParam("L", "contact", "swing_arc", np.array(axis, float), CENTRE)
    return blend_parameter_components(xp, (bp,), {"contact": points}, (0.0, 0.0, 0.0), TARGET)["L"]


def test_swing_arc_is_the_signed_arc_length_from_the_target():
    r = math.hypot(TARGET[0] - CENTRE[0], TARGET[1] - CENTRE[1])
    t0 = math.atan2(TARGET[1] - CENTRE[1], TARGET[0] - CENTRE[0])
    phi = np.linspace(-2.5, 2.5, 41)
    for radius in (0.3, r, 1.2):          # on the circle through T, inside and outside it: the same angle
        p = (CENTRE[0] + radius * np.cos(t0 + phi), CENTRE[1] + radius * np.sin(t0 + phi), np.full(41, 1.3))
        np.testing.assert_allclose(arc(p), r * phi, atol=1e-12)
        np.testing.assert_allclose(arc(p, axis=(0, 0, -1.0)), -r * phi, atol=1e-12)
        one = [arc(tuple(float(c[i]) for c in p), xp=FloatOps) for i in range(41)]
        assert all(type(v) is float for v in one)
        np.testing.assert_allclose(one, r * phi, atol=1e-12)


def test_swing_arc_about_a_tilted_axis_reads_the_angle_in_the_plane_normal_to_it():
    """The arc is r · φ with r the target's distance from the axis and φ the point's angle about the
    axis from the target's direction: the same about any axis, here the forward one and a tilted one
    (a golf swing's plane); a point's offset along the axis does not change it."""
    for axis in ((1.0, 0.0, 0.0), (0.6, 0.0, 0.8)):
        a = np.array(axis) / np.linalg.norm(axis)
        c = np.array([0.0, 0.0, 1.2])
        bp = BlendParam("F", "hand_mid", "swing_arc", a, c)
        t = np.array(TARGET) - c
        t -= (t @ a) * a
        r = np.linalg.norm(t)
        e1, e2 = t / r, np.cross(a, t / r)
        phi = np.linspace(-3.0, 3.0, 41)
        for radius, along in ((0.1, 0.0), (0.5, 0.3), (0.9, -0.4)):
            p = c + radius * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2) + along * a
            got = blend_parameter_components(ArrayOps, (bp,), {"hand_mid": tuple(p.T)}, (0.0, 0.0, 0.0), TARGET)["F"]
            np.testing.assert_allclose(got, r * phi, atol=1e-12)
            one = blend_parameter_components(FloatOps, (bp,), {"hand_mid": tuple(float(v) for v in p[7])},
                                             (0.0, 0.0, 0.0), TARGET)["F"]
            assert type(one) is float and abs(one - r * phi[7]) < 1e-12


def test_the_bat_tells_the_finish_from_the_follow_through_by_the_hands_clock():
    """A golf finish wraps the club behind the back, pointing at the target's side again: the
    contact point's arc L turns back toward 0 after the follow-through, while the hands' clock F
    keeps rising past the lead shoulder (90°). The bat's trunk keeps turning on into the finish
    instead of unwinding with L (issue 13: the finish was animated as the contact posture)."""
    from toolpuppet.app.mocap import import_mocap
    from toolpuppet.app.profiles import CALIBRATION_DIR
    from toolpuppet.core.naturalness import avatar_posture
    take = import_mocap(CALIBRATION_DIR / "mocap" / "cmu_64_01_golf_swing.bvh", "bat")
    L, F = take.blend["L"], take.blend["F"]
    peak = int(np.argmax(L))                               # the follow-through: the club head furthest past T
    finish = np.arange(peak, len(L))
    assert L[-1] < 0.5 * L[peak]                           # L comes back toward the target's bearing ...
    r = 0.2062
    assert F[-1] > r * np.radians(90) and F[peak] < r * np.radians(90)   # ... the hands rise past the lead shoulder
    av = avatar_posture(take.avatar)
    for k in ("pelvis_yaw", "chest_yaw"):                  # no unwinding after the follow-through
        assert av[k][finish].min() >= av[k][peak] - np.radians(1)
    by_L_alone = take.profile.posture({"L": float(L[-1]), "F": 0.0})["chest_yaw"]
    assert av["chest_yaw"][-1] > by_L_alone + np.radians(30)
    assert np.degrees(av["twist"][finish]).min() > 5       # the chest leads the pelvis all through


def test_a_swing_that_misses_the_target_crosses_it_continuously():
    y = np.linspace(-0.6, 0.6, 121)       # a straight pass 0.15 m short of T, from its right to its left
    p = (np.full(121, TARGET[0] - 0.15), TARGET[1] + y, np.full(121, 1.0))
    s = arc(p)
    assert np.all(np.diff(s) > 0) and s[0] < 0 < s[-1]
    assert np.abs(np.diff(s)).max() < 3 * np.abs(np.diff(s)).mean()
    unsigned = np.hypot(p[0] - TARGET[0], p[1] - TARGET[1])        # the patent's L: a V, the same both sides
    np.testing.assert_allclose(unsigned, unsigned[::-1], atol=1e-12)


def test_follow_through_turns_on_toward_the_target_not_back_into_a_wind_up():
    t = np.arange(180) / 60                                  # one bat_swing: wind-up, contact ~1.65 s, finish
    pos, quat = motion("bat_swing")(t)
    yaw = {}
    for name in ("bat", "bat_patent"):
        pose = Animator(load_profile(name)).animate(pos, quat, t)
        yaw[name] = measure_posture(roles_of(pose.skeleton.names, pose.positions))["chest_yaw"]
        if name == "bat":
            L = pose.blend["L"]
    wind, contact, follow = t < 1.35, np.argmin(np.abs(L[(t > 1.4) & (t < 1.9)])) + np.argmax(t > 1.4), (t > 1.7) & (t < 2.1)
    assert L[wind].max() < 0 < L[follow].min()
    ours = yaw["bat"]
    assert ours[follow].min() > ours[contact] > ours[wind].max()                  # left of contact after, right before
    assert np.all(np.diff(ours[(t > 1.5) & (t < 2.0)]) > 0)                        # turning left all through the swing
    patent = yaw["bat_patent"]
    assert patent[follow].min() < patent[contact]                                  # the fault: the follow-through turns back


@pytest.mark.parametrize("axis, origin, key", [("[0, 0, 0]", "[0.05, 0.0, 0.0]", "blend.L.axis"),
                                               ("[0, 0, 1]", "[0.82, 0.05, 0.0]", "blend.L.origin"),
                                               ("[0.82, 0.05, 0.8]", "[0.0, 0.0, 0.2]", "blend.L.origin")])
def test_a_bad_swing_axis_is_refused_with_its_key(tmp_path, axis, origin, key):
    from toolpuppet.app.profiles import CALIBRATION_DIR
    text = (CALIBRATION_DIR / "bat.toml").read_text()
    old = 'axis = [0, 0, 1]                  # counter-clockwise seen from above: from the right, through T, to the left\norigin = [0.05, 0.0, 0.0]'
    assert old in text
    path = tmp_path / "bat.toml"
    path.write_text(text.replace(old, f"axis = {axis}\norigin = {origin}"))
    with pytest.raises(ConfigError) as e:
        load_profile(str(path))
    assert e.value.key == key and str(path) in str(e.value)
