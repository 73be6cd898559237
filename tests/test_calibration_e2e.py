"""calibrate → save → live, end to end against the emulators: sim:// (a person pivoting the tool,
then holding the guided pose), the serial IMU emulator on a pty (static poses for the IMU
mounting; a guided pose for an orientation-only grip), the CAN measuring arm on a virtual bus
(pivoting), the OAK camera emulator (`oak://?emulate=pivot_rock` for the grip; the world tag for
`calibrate camera`, then live poses placed by the saved extrinsics); posture fits from example files."""

import shutil
import time

import numpy as np
import pytest

from toolpuppet.app.calibrate import calibrate_grip, calibrate_imu_mount, calibrate_posture
from toolpuppet.app.emulate_serial import SerialEmulator
from toolpuppet.app.live import run_live
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.calibration import (GUIDED_HAND_MATRIX, STATIC_POSES, pivot_rocking_motion,
                                         static_poses_motion)
from toolpuppet.core.grip import hand_pose
from toolpuppet.core.motions import MOTIONS
from toolpuppet.core.profile import rpy_quat
from toolpuppet.core.rotations import matrix_to_quat, quat_angle, quat_conj, quat_mul, quat_rotate
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.uri import open_source


def copy_profile(tmp_path, name, extra=()):
    for f in (f"{name}.toml", *extra):
        shutil.copy(CALIBRATION_DIR / f, tmp_path / f)
    return tmp_path / f"{name}.toml"


def lines():
    got = []
    return got, got.append


GRIP_P = np.array([0.012, -0.018, 0.015])
GRIP_Q = rpy_quat(np.array([12.0, -68.0, -25.0]))
GUIDED_TOOL = quat_mul(matrix_to_quat(GUIDED_HAND_MATRIX), quat_conj(GRIP_Q))   # R_tool = R_hand R_gripᵀ


@pytest.mark.parametrize("hand", ["right", "left"])
def test_readme_grip_example_with_sim_pivot_rock(tmp_path, hand):
    """The README's no-hardware grip calibration (`--source sim://pivot_rock`; drill_push, which
    never rocks the tool, was refused): it finds the profile's own grip again and writes it to
    --output, leaving the shipped profile alone."""
    shipped = (CALIBRATION_DIR / "drill.toml").read_text()
    out_file = tmp_path / "drill_sim.toml"
    text, out = lines()
    rc = calibrate_grip("drill", f"sim://pivot_rock?hand={hand}&speed=4", hand=hand, output=str(out_file),
                        seconds=2.0, still_s=0.25, timeout_s=15, out=out)
    assert rc == 0, "\n".join(text)
    want, got = load_profile("drill").grips[hand], load_profile(out_file).grips[hand]
    assert np.linalg.norm(got.position - want.position) <= 0.002
    assert np.degrees(quat_angle(got.rotation, want.rotation)) < 1.0
    assert (CALIBRATION_DIR / "drill.toml").read_text() == shipped


def test_grip_sim_calibrate_save_live(tmp_path, monkeypatch):
    monkeypatch.setitem(MOTIONS, "calib_pivot", pivot_rocking_motion(GRIP_P, [0.45, -0.25, 1.05], hold_quat=GUIDED_TOOL,
                                                                      tool="drill"))
    prof = copy_profile(tmp_path, "drill")
    text, out = lines()
    rc = calibrate_grip(str(prof), "sim://calib_pivot?rate=100&noise=0.001&rot_noise=0.2&speed=4", hand="right",
                        seconds=1.8, still_s=0.5, timeout_s=10, out=out)
    assert rc == 0, "\n".join(text)
    assert any("good" in t and "residual" in t for t in text) and any("rocked" in t for t in text)
    p = load_profile(prof)
    g = p.grips["right"]
    assert np.linalg.norm(g.position - GRIP_P) <= 0.002           # 1 mm tracking noise
    assert np.degrees(quat_angle(g.rotation, GRIP_Q)) < 1.0
    prov = p.extras["provenance"]["grip_right"]
    assert prov["method"] == "pivot, guided pose" and prov["source"].startswith("sim://calib_pivot") and prov["residual"] < 0.003
    assert np.allclose(p.grips["left"].position, [0.07, 0.05, 0.06])   # the other hand untouched
    # Live with the new grip: the hand target sits at the calibrated grip point.
    text, out = lines()
    assert run_live("sim://drill_push?rate=100", str(prof), seconds=1.3, out=out) == 0
    assert any("animated" in t for t in text), text
    tool_pos, tool_quat = MOTIONS["drill_push"](np.array([1.0]))
    hand, _ = hand_pose(tool_pos, tool_quat, g)
    assert np.linalg.norm(hand - (tool_pos + quat_rotate(tool_quat, GRIP_P))) <= 0.002


def test_grip_sim_refuses_a_tool_that_was_not_rocked(tmp_path, monkeypatch):
    monkeypatch.setitem(MOTIONS, "calib_still", pivot_rocking_motion(GRIP_P, [0.45, -0.25, 1.05], amplitude_deg=0.0))
    prof = copy_profile(tmp_path, "drill")
    before = prof.read_bytes()
    text, out = lines()
    rc = calibrate_grip(str(prof), "sim://calib_still?rate=100&speed=4", seconds=0.8, out=out)
    assert rc == 1 and prof.read_bytes() == before
    assert any("refused: degenerate pivot data: the tool was hardly rotated" in t for t in text), text


def test_calibrate_reports_bad_inputs(tmp_path):
    text, out = lines()
    assert calibrate_grip("no_such_tool", "sim://drill", out=out) == 2 and "no tool profile" in text[-1]
    assert calibrate_grip("drill", "tcp://x", out=out) == 2 and "unknown source scheme" in text[-1]
    assert calibrate_grip("drill", "sim://drill", grip="claw", out=out) == 2 and "--grip" in text[-1]
    assert calibrate_imu_mount("drill", "sim://drill", out=out) == 2 and "not an IMU source" in text[-1]


@pytest.mark.parametrize("protocol", ["witmotion", "bno08x-rvc"])
def test_imu_mount_serial_calibrate_save_live(tmp_path, monkeypatch, protocol):
    mount = rpy_quat(np.array([20.0, -35.0, 110.0]))
    poses = [STATIC_POSES[n][0] for n in ("flat", "upright", "side")]
    # each pose held 2.5 s: at load ~14 a 1.2 s hold was sometimes over before the 0.5 s still window
    # was seen, and the calibration took the next pose for it and then waited for a fourth
    monkeypatch.setitem(MOTIONS, "calib_static", static_poses_motion(poses, hold_s=2.5, move_s=0.3, tool="hammer"))
    prof = copy_profile(tmp_path, "hammer", ["hammer_posture.npz"])
    wit = protocol == "witmotion"
    emu = SerialEmulator(protocol, "calib_static", rate=100 if wit else None, baud=115200 if wit else None,
                         noise=0.3, heading_deg=25.0, mount_quat=mount, seed=4)
    uri = f"serial://{emu.start()}?protocol={protocol}" + ("&baud=115200" if wit else "")
    text, out = lines()
    try:
        rc = calibrate_imu_mount(str(prof), uri, still_s=0.5, timeout_s=10, out=out)
    finally:
        emu.close()
    assert rc == 0, "\n".join(text)
    p = load_profile(prof)
    imu = p.extras["imu"]
    assert np.degrees(quat_angle(rpy_quat(np.array(imu["mount_rpy_deg"])), mount)) <= 0.5
    assert abs(imu["heading_deg"] - 25.0) < 0.5
    assert p.extras["provenance"]["imu"]["residual_deg"] < 0.5
    # Live: the same module playing the hammer motion now gives the true tool orientation.
    emu = SerialEmulator(protocol, "hammer", rate=100 if wit else None, baud=115200 if wit else None,
                         heading_deg=25.0, mount_quat=mount, seed=5)
    uri = f"serial://{emu.start()}?protocol={protocol}" + ("&baud=115200" if wit else "")
    try:
        drv = open_source(uri, profile=p)
        ring = RingBuffer(1024)
        with drv:
            drv.start(ring)
            time.sleep(0.4)
        got = ring.read_new()[5:]
        # each sample against the frames sent in the 0.3 s before it arrived (a loaded machine reads
        # the pty late, so the newest frame sent is not always the one a sample came from)
        truth = list(emu.truth)          # a copy: the emulator's thread appends to it
        errs = [min(np.degrees(quat_angle(s.orientation, q)) for h, _k, q, _t in truth
                    if s.host_time_ns - 300_000_000 <= h <= s.host_time_ns) for s in got[:20]]
        assert len(got) > 10 and max(errs) < 1.0, errs
        text, out = lines()
        assert run_live(uri, str(prof), seconds=1.3, out=out) == 0
        assert any("animated" in t for t in text), text
    finally:
        emu.close()


def test_grip_orientation_from_a_guided_pose_on_an_imu(tmp_path, monkeypatch):
    # An IMU gives no position: the grip point is kept, the orientation is measured.
    monkeypatch.setitem(MOTIONS, "calib_guided", static_poses_motion([GUIDED_TOOL], hold_s=5.0, tool="hammer"))
    prof = copy_profile(tmp_path, "hammer", ["hammer_posture.npz"])
    emu = SerialEmulator("bno08x-rvc", "calib_guided", noise=0.2, seed=6)
    text, out = lines()
    try:
        rc = calibrate_grip(str(prof), f"serial://{emu.start()}?protocol=bno08x-rvc", still_s=0.5, timeout_s=10, out=out)
    finally:
        emu.close()
    assert rc == 0, "\n".join(text)
    assert any("orientation only" in t for t in text)
    g = load_profile(prof).grips["right"]
    assert np.allclose(g.position, [0.07, -0.025, 0.0])
    assert np.degrees(quat_angle(g.rotation, GRIP_Q)) < 1.0
    text, out = lines()
    assert calibrate_grip(str(prof), "serial:///dev/null?protocol=bno08x-rvc", grip="keep", out=out) == 1
    assert "nothing to calibrate" in text[-1]


# --- posture ---------------------------------------------------------------------------------

def write_examples(path, tool, inputs, outputs, X, Y):
    rows = ",\n".join("  { " + ", ".join(f"{n} = {v!r}" for n, v in zip(inputs + outputs, [*x, *y])) + " }"
                      for x, y in zip(X.tolist(), Y.tolist()))
    path.write_text(f'schema = 1\ntool = "{tool}"\ninputs = {inputs!r}\noutputs = {outputs!r}\n'
                    f"examples = [\n{rows},\n]\n".replace("'", '"'))
    return path


CASES = {
    # tool: inputs, outputs, X (5 examples), truth function of X → Y
    "drill": (["Z"], ["bend", "squat"], np.array([[0.6], [0.8], [1.0], [1.2], [1.4]]),
              lambda X: np.stack([0.9 - 0.9 * (X[:, 0] - 0.6), np.clip(1.2 - X[:, 0], 0, 1)], 1)),
    "rag_patent": (["X", "Z"], ["side_bend", "squat"], np.array([[-0.3, -0.2], [-0.1, 0.1], [0.0, -0.4], [0.2, 0.0], [0.35, -0.1]]),
            lambda X: np.stack([0.9 * X[:, 0], -1.3 * X[:, 1] - 0.25 * X[:, 0]], 1)),
    "hammer": (["Z"], ["bend", "squat"], np.array([[0.5], [0.7], [0.9], [1.1], [1.3]]),
               lambda X: np.stack([0.9 - 0.8 * (X[:, 0] - 0.5), np.maximum(0.0, 1.0 - X[:, 0])], 1)),
}


@pytest.mark.parametrize("tool", list(CASES))
def test_posture_calibrate_save_live(tmp_path, tool):
    inputs, outputs, X, truth = CASES[tool]
    prof = copy_profile(tmp_path, tool, ["hammer_posture.npz"] if tool == "hammer" else [])
    ex = write_examples(tmp_path / "ex.toml", tool, inputs, outputs, X, truth(X))
    old_model = (tmp_path / "hammer_posture.npz").read_bytes() if tool == "hammer" else None
    text, out = lines()
    assert calibrate_posture(str(prof), str(ex), out=out) == 0, "\n".join(text)
    assert any("leave-one-out" in t for t in text) and any("fit: good" in t for t in text)
    p = load_profile(prof)
    got = p.posture({n: X[:, i] for i, n in enumerate(inputs)})
    for j, o in enumerate(outputs):
        assert np.allclose(got[o], truth(X)[:, j], atol=1e-5), o           # reproduces the 5 pairs
    if tool == "rag_patent":
        assert p.constants == pytest.approx({"k": 0.9, "m": -1.3, "n": 0.25}, abs=1e-6)
    else:   # between the examples: between their values (these examples are monotone)
        mid = (X[:-1, 0] + X[1:, 0]) / 2
        between = p.posture({"Z": mid})["bend"]
        y = truth(X)[:, 0]
        assert np.all((between <= np.maximum(y[:-1], y[1:]) + 1e-3) & (between >= np.minimum(y[:-1], y[1:]) - 1e-3))
    if tool == "hammer":    # the examples fit the table joined to the model; the mocap fit is kept
        assert (tmp_path / "hammer_posture.npz").read_bytes() == old_model
        assert "forward_bend" in p.posture.outputs
    assert p.extras["provenance"]["posture"]["samples"] == 5
    motion = {"drill": "drill_push", "rag_patent": "rag_wipe", "hammer": "hammer_strikes"}[tool]
    text, out = lines()
    assert run_live(f"sim://{motion}?rate=60", str(prof), seconds=1.2, out=out) == 0
    assert any("animated" in t for t in text), text


def test_posture_examples_for_another_tool_or_map_refused(tmp_path):
    prof = copy_profile(tmp_path, "drill")
    before = prof.read_bytes()
    X = np.array([[0.6], [0.8], [1.0]])
    text, out = lines()
    ex = write_examples(tmp_path / "ex.toml", "hammer", ["Z"], ["bend", "squat"], X, np.ones((3, 2)))
    assert calibrate_posture(str(prof), str(ex), out=out) == 2 and "examples are for 'hammer'" in text[-1]
    ex = write_examples(tmp_path / "ex.toml", "drill", ["L"], ["bend", "squat"], X, np.ones((3, 2)))
    assert calibrate_posture(str(prof), str(ex), out=out) == 2 and "inputs" in text[-1] and str(ex) in text[-1]
    ex = write_examples(tmp_path / "ex.toml", "drill", ["Z"], ["bend"], X, np.ones((3, 1)))
    assert calibrate_posture(str(prof), str(ex), out=out) == 2 and "'squat'" in text[-1]
    assert prof.read_bytes() == before


def test_grip_can_encoder_rig_calibrate_save_live(tmp_path, monkeypatch):
    # The 6-joint measuring arm of calibration/rigs on a virtual CAN bus: encoders, no noise.
    from toolpuppet.app.emulate_can import CanRigEmulator

    monkeypatch.setitem(MOTIONS, "calib_pivot_can", pivot_rocking_motion(GRIP_P, [0.45, -0.25, 1.05], hold_quat=GUIDED_TOOL,
                                                                          tool="drill"))
    prof = copy_profile(tmp_path, "drill")
    emu = CanRigEmulator("measuring_arm6", "calib_pivot_can", transport="virtual", channel="calib-e2e", speed=2.0)
    uri = emu.start()
    try:
        text, out = lines()
        rc = calibrate_grip(str(prof), uri, hand="right", seconds=3.6, still_s=0.5, timeout_s=10, out=out)
        assert rc == 0, "\n".join(text)
        g = load_profile(prof).grips["right"]
        assert np.linalg.norm(g.position - GRIP_P) <= 0.002
        assert np.degrees(quat_angle(g.rotation, GRIP_Q)) < 1.0
        text, out = lines()
        assert run_live(uri, str(prof), seconds=1.3, out=out) == 0
        assert any("animated" in t for t in text), text
    finally:
        emu.close()


# --- the OAK camera emulator -------------------------------------------------------------------

def _oak_live_samples(uri, profile, n=6, timeout_s=30.0):
    """At least `n` valid samples of the emulated camera (it renders on the wall clock and skips
    what it misses, so a fixed time gave 3 of 4 on a loaded machine), or what came in `timeout_s`."""
    drv = open_source(uri, profile=profile)
    ring = RingBuffer(1024)
    got = []
    with drv:
        drv.start(ring)
        end = time.monotonic() + timeout_s
        while len(got) < n and time.monotonic() < end:
            got += [s for s in ring.read_new() if s.valid]
            time.sleep(0.05)
    return got


def test_grip_oak_emulator_calibrate_save_live(tmp_path):
    # A person in front of the (emulated) OAK-D rocks the rag about its grip, then holds the guided pose.
    pytest.importorskip("depthai")
    from toolpuppet.drivers.oak_emulator import PIVOT_GRIP, PIVOT_GRIP_RPY_DEG
    from toolpuppet.core.animator import Animator

    prof = copy_profile(tmp_path, "rag")
    text, out = lines()
    # The emulator renders on the wall clock and skips the frames it misses: 18 s of its 20 s of
    # rocking, so a loaded machine (2-3.5 frames/s at load 12-16 on 2 cores: 28 frames in 8 s, 25
    # in 11 s) still gets the 30 the pivot fit needs.
    rc = calibrate_grip(str(prof), "oak://?emulate=pivot_rock", hand="right", seconds=18.0, still_s=1.5,
                        timeout_s=15, out=out)
    assert rc == 0, "\n".join(text)
    p = load_profile(prof)
    g = p.grips["right"]
    assert np.linalg.norm(g.position - PIVOT_GRIP) <= 0.002, g.position          # was [-0.025, 0, 0]
    assert np.degrees(quat_angle(g.rotation, rpy_quat(PIVOT_GRIP_RPY_DEG))) < 1.0
    prov = p.extras["provenance"]["grip_right"]
    assert prov["method"] == "pivot, guided pose" and prov["source"] == "oak://?emulate=pivot_rock"
    # Live with the saved profile: the camera watches the rag wiping; the avatar's right-hand target
    # is the true rag pose carrying the true grip point.
    got = _oak_live_samples("oak://?emulate=rag_wipe", p)
    assert len(got) >= 5
    tool_pos, tool_quat = MOTIONS["rag_wipe"](np.array([s.device_time for s in got]))
    pose = Animator(p).animate(np.array([s.position for s in got]), np.array([s.orientation for s in got]),
                               np.array([s.device_time for s in got]))
    hand = pose.hand_targets["right"][0]
    want = tool_pos + quat_rotate(tool_quat, np.broadcast_to(PIVOT_GRIP, tool_pos.shape))
    err = np.linalg.norm(hand - want, axis=-1)
    assert np.median(err) <= 0.003 and err.max() <= 0.006, err
    text, out = lines()
    assert run_live("oak://?emulate=rag_wipe", str(prof), seconds=1.3, out=out) == 0
    assert any("animated" in t for t in text), text


def test_camera_extrinsics_oak_emulator_cli_then_live(tmp_path, capsys):
    # `toolpuppet calibrate camera --source 'oak://?emulate=rag_wipe'`: the emulated scene has the
    # world tag where the command expects it; the saved extrinsics then place the live tool poses.
    pytest.importorskip("depthai")
    import json
    import sys

    from toolpuppet.app.cli import main
    from toolpuppet.drivers.oak_emulator import EmulatorConfig
    from toolpuppet.core.pnp import rotation_angle
    from toolpuppet.core.rotations import quat_to_matrix

    switch = sys.getswitchinterval()
    cam = tmp_path / "camera_test.json"
    try:
        rc = main(["calibrate", "camera", "--source", "oak://?emulate=rag_wipe", "--seconds", "2", "--output", str(cam)])
        printed = capsys.readouterr()
        assert rc == 0, printed
        assert "residual" in printed.out and str(cam) in printed.out
        # without the world tag in the scene, the same command refuses with the reason
        assert main(["calibrate", "camera", "--source", "oak://?emulate=rag_wipe&world_tag=0", "--seconds", "1",
                     "--output", str(tmp_path / "none.json")]) == 2
        assert "world tag 0" in capsys.readouterr().err and not (tmp_path / "none.json").exists()
    finally:
        sys.setswitchinterval(switch)
    cfg = EmulatorConfig()
    d = json.loads(cam.read_text())
    t = np.array(d["camera_to_world"]["position"])
    R = quat_to_matrix(np.array(d["camera_to_world"]["quat_xyzw"]))
    assert np.linalg.norm(t - np.asarray(cfg.camera_eye)) <= 0.005
    assert np.degrees(rotation_angle(R, cfg.R_world_cam())) <= 0.5

    def live_error(path):
        got = _oak_live_samples(f"oak://?emulate=rag_wipe&extrinsics={path}", load_profile("rag"))
        assert len(got) >= 4
        pos, _ = MOTIONS["rag_wipe"](np.array([s.device_time for s in got]))
        return np.median(np.linalg.norm(np.array([s.position for s in got]) - pos, axis=-1))

    assert live_error(cam) <= 0.006
    d["camera_to_world"]["position"] = (t + [0.0, 0.05, 0.0]).tolist()       # a camera 5 cm off
    (tmp_path / "off.json").write_text(json.dumps(d))
    assert live_error(tmp_path / "off.json") >= 0.04                           # the saved file is what places it
    text, out = lines()
    assert run_live(f"oak://?emulate=rag_wipe&extrinsics={cam}", "rag", seconds=1.3, out=out) == 0
    assert any("animated" in t for t in text), text
