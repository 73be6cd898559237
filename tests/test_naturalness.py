"""Issue #13's must-shows against real people: every shipped clip imported for its tool, animated by
blend+IK and by the IK-only baseline, and scored on its held-out frames (the last 30 %, which
`calibrate posture --from-bvh` never fits on).

Each check asserts the issue's threshold AND that blend+IK beats IK-only. Checks the avatar does
not meet yet are strict xfails whose reason is the figure measured when they were written (one
loaded-machine run, blend+IK vs IK-only): when a change meets one, its XPASS fails the run, and the
entry is deleted here. Never loosen a threshold.
"""

import numpy as np
import pytest

from toolpuppet.app.mocap import import_mocap
from toolpuppet.app.naturalness import score_take
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.mocap_fit import HELD_OUT_SHARE, held_out_frames
from toolpuppet.core.naturalness import compare_measure, hand_figures

MOCAP = CALIBRATION_DIR / "mocap"
CLIPS = {
    "golf": ("cmu_64_01_golf_swing.bvh", "bat"),
    "axe": ("cmu_79_01_chopping_wood.bvh", "axe"),
    "hammering": ("cmu_62_08_hammering_nail.bvh", "hammer"),
    "washing": ("cmu_143_27_washing_window.bvh", "rag"),
    "broom": ("cmu_143_28_sweeping_push_broom.bvh", "broom"),
    "digging": ("cmu_80_05_digging.bvh", "spade"),
}
DEG, MM = np.radians(1.0), 1e-3
# check → (figure, threshold); posture RMS must be at or below, twist sign and reach at or above
RMS_LIMITS = {"twist": 15 * DEG, "pelvis_yaw": 20 * DEG, "chest_yaw": 25 * DEG, "forward_bend": 8 * DEG,
              "side_bend": 8 * DEG, "pelvis_shift_x": 40 * MM, "pelvis_shift_y": 40 * MM, "pelvis_drop": 15 * MM,
              "knee_l": 10 * DEG, "knee_r": 10 * DEG}
TWIST_SIGN = 0.9            # share of frames (actor's twist ≥ 5°) with the actor's sign
HAND_MEDIAN = 20 * MM
REACHABLE = 0.9
CHECKS = ("twist_sign", *RMS_LIMITS, "hand_median", "reachable")

# (clip, check) → the figure measured, blend+IK vs IK-only (deg, mm, share)
NOT_YET = {
    ("golf", "hand_median"): "85 vs 79 mm",
    ("golf", "reachable"): "26 % vs 30 %",
    ("axe", "pelvis_yaw"): "RMS 9.3 vs 7.9 deg",
    ("axe", "hand_median"): "14 vs 14 mm",
    ("broom", "pelvis_shift_x"): "RMS 27.5 vs 27.5 mm",
    ("broom", "hand_median"): "57 vs 65 mm",
    ("broom", "reachable"): "0 % vs 100 %",
    ("digging", "pelvis_yaw"): "RMS 4.4 vs 3.1 deg",
    ("digging", "pelvis_drop"): "RMS 19 vs 4 mm",
    ("digging", "knee_l"): "RMS 16.5 vs 4.0 deg",
    ("digging", "knee_r"): "RMS 9.1 vs 3.0 deg",
    ("digging", "hand_median"): "66 vs 59 mm",
    ("digging", "reachable"): "0 % vs 100 %",
}


@pytest.fixture(scope="module")
def scored():
    cache = {}

    def get(clip):
        if clip not in cache:
            file, tool = CLIPS[clip]
            take = import_mocap(MOCAP / file, tool)
            cache[clip] = score_take(take, held_out_frames(len(take.t), HELD_OUT_SHARE))
        return cache[clip]
    return get


def _figures(nat, check):
    """(blend+IK, IK-only, better-than-baseline) of one check."""
    if check == "twist_sign":
        a, b = (nat.rows[r]["twist"]["sign"] for r in ("blend+IK", "IK-only"))
        return a, b, a >= TWIST_SIGN and a >= b
    if check in RMS_LIMITS:
        a, b = (nat.rows[r][check]["rms"] for r in ("blend+IK", "IK-only"))
        return a, b, a <= RMS_LIMITS[check] and a < b
    key = "hand_median" if check == "hand_median" else "reachable"
    a, b = (nat.hands[r][key] for r in ("blend+IK", "IK-only"))
    # beaten, or tied where neither can be beaten (both hands on the real ones, all frames reached)
    if check == "hand_median":
        return a, b, a <= HAND_MEDIAN and a <= max(b, 1 * MM)
    return a, b, a >= REACHABLE and a >= b


def _params():
    for clip in CLIPS:
        for check in CHECKS:
            reason = NOT_YET.get((clip, check))
            marks = [pytest.mark.xfail(strict=True, reason=f"not met yet: {reason}")] if reason else []
            yield pytest.param(clip, check, marks=marks, id=f"{clip}-{check}")


@pytest.mark.parametrize("clip, check", list(_params()))
def test_held_out_naturalness(scored, clip, check):
    nat = scored(clip)
    a, b, ok = _figures(nat, check)
    assert ok, f"{clip} {check}: blend+IK {a:.4g}, IK-only {b:.4g}"


def test_no_profile_was_fitted_on_the_frames_scored_here():
    """A profile fitted from mocap records its split (the map's, and a joined part's fitted apart, as
    the axe's grip slide); the frames this test scores must be held out."""
    for clip, (file, tool) in CLIPS.items():
        for section in ("posture", "posture_plus"):
            prov = load_profile(tool).extras.get("provenance", {}).get(section, {})
            note = prov.get("note", "")
            if file in prov.get("source", ""):
                take_n = len(import_mocap(MOCAP / file, tool).t)
                h = held_out_frames(take_n, HELD_OUT_SHARE)
                assert f"{file} frames {h[0]}-{h[-1]} of {take_n}" in note, (clip, section, note)


def test_the_score_tells_a_good_imitation_from_a_bad_one():
    """The scoring itself: the actor against himself is perfect, a lagging copy is worse, a mirrored
    one has the wrong sign."""
    rng = np.random.default_rng(4)
    twist = np.radians(30) * np.sin(np.linspace(0, 6, 90)) + rng.normal(0, 0.01, 90)
    same = compare_measure("twist", twist, twist)
    assert same["rms"] == 0 and same["corr"] == pytest.approx(1) and same["sign"] == 1
    late = compare_measure("twist", twist, np.roll(twist, 10))
    assert late["rms"] > 0.1 and late["corr"] < 0.9
    assert compare_measure("twist", twist, -twist)["sign"] == 0
    # a heading a full turn off is the same heading
    assert compare_measure("pelvis_yaw", twist, twist + 2 * np.pi)["rms"] == pytest.approx(0, abs=1e-12)
    # head_follow is undefined where the target is straight ahead: those frames are left out
    follow = np.where(np.arange(90) % 3 == 0, np.nan, 0.5)
    f = compare_measure("head_follow", follow, np.full(90, 0.25))
    assert f["rms"] == pytest.approx(0.25) and f["actor_lo"] == 0.5
    assert np.isnan(compare_measure("head_follow", np.full(5, np.nan), np.zeros(5))["rms"])
    hands = {"right": rng.normal(0, 1, (90, 3))}
    h = hand_figures(hands, {"right": hands["right"] + [0.01, 0, 0]}, {"right": np.arange(90) % 10 != 0})
    assert h["hand_median"] == pytest.approx(0.01) and h["reachable"] == pytest.approx(0.9)
