"""OAK recordings: frames replay through the depthai host nodes into the same samples; detections
replay without them; the generic replay:// dispatches to the frames replay; damage is refused; calibration."""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("depthai")

from toolpuppet.app.calibrate_camera import calibrate_camera, emulated_calibration_frames  # noqa: E402
from toolpuppet.core.pnp import rotation_angle  # noqa: E402
from toolpuppet.core.rotations import matrix_to_quat  # noqa: E402
from toolpuppet.drivers import RingBuffer, SourceError, open_source  # noqa: E402
from toolpuppet.drivers.oak_camera import load_extrinsics  # noqa: E402
from toolpuppet.drivers.oak_session import iter_frames, open_oak_session, recorded_samples, replay_oak  # noqa: E402
from toolpuppet.drivers.session import Recorder, SessionError  # noqa: E402
from toolpuppet.drivers.session_replay import replay_samples  # noqa: E402

SHIPPED = Path(__file__).resolve().parent.parent / "replay_logs" / "camera_rag"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("oak") / "take"
    # the emulator runs on the wall clock and skips the ticks it misses: 1.5 s of them, so a loaded
    # machine still records a few frames (0.4 s gave 1 under load, and the tests need 2)
    drv = open_source("oak://?emulate=rag_wipe&seconds=1.5&fps=10&record_frames=1")
    rec = Recorder(d, source_uri=drv.name, tool="rag")
    drv.record_to(rec)
    ring = RingBuffer()
    drv.start(ring)
    assert drv.join(30)
    drv.close()
    rec.close()
    return d, ring.read_new()


def test_frames_recording_replays_into_the_same_samples(recorded):
    d, live = recorded
    assert len(live) >= 2          # real-time emulation may skip frames on a slow machine
    again = replay_oak(d, "frames")
    assert len(again) == len(live)
    assert all(a.same_as(b) for a, b in zip(live, again))
    dets = replay_oak(d, "detections")
    assert all(a.same_as(b) for a, b in zip(live, dets))
    generic = replay_samples(d)                      # replay://: the frames again, by stream kind
    assert all(a.same_as(b) for a, b in zip(live, generic))


def test_replay_via_uri(recorded):
    d, live = recorded
    src = open_source(f"oak://?replay={d}&rerun=detections&speed=max")
    ring = RingBuffer()
    src.start(ring)
    assert src.join(20)
    src.close()
    got = ring.read_new()
    assert [s.seq for s in got] == [s.seq for s in live]


def test_manifest_and_damage(recorded, tmp_path):
    d, _ = recorded
    m = json.loads((d / "manifest.json").read_text())
    kinds = {s["name"]: s["kind"] for s in m["streams"]}
    assert kinds == {"oak": "samples", "oak_detections": "oak-detections", "oak_frames": "oak-frames"}
    sess = open_oak_session(d)
    assert sess.intrinsics.width == 640 and sess.rig.tag_id == 3
    # a detections-only copy cannot rerun frames
    import shutil
    c = tmp_path / "nof"
    shutil.copytree(d, c)
    (c / "oak_frames.tprec").unlink()
    mm = json.loads((c / "manifest.json").read_text())
    mm["streams"] = [s for s in mm["streams"] if s["kind"] != "oak-frames"]
    (c / "manifest.json").write_text(json.dumps(mm))
    with pytest.raises(SourceError, match="record-frames"):
        replay_oak(c, "frames")
    assert len(replay_oak(c, "auto")) > 0
    # a flipped byte inside a frame record is refused, naming the offset
    b = tmp_path / "bad"
    shutil.copytree(d, b)
    f = b / "oak_frames.tprec"
    raw = bytearray(f.read_bytes())
    raw[200] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(SessionError, match="byte offset"):
        replay_oak(b, "frames")


@pytest.mark.parametrize("stream", ["oak_frames", "oak_detections"])
def test_a_stream_cut_mid_record_is_named_in_replay_and_status(recorded, tmp_path, capsys, stream):
    """A cut `oak_frames.tprec` (or detections) replays up to the cut, and the user is told: the
    replay summary names the file and offset, the live status names it as its last error."""
    import shutil
    import warnings

    from toolpuppet.app.cli import main
    from toolpuppet.drivers.session import read_records
    d, live = recorded
    c = tmp_path / "cut"
    shutil.copytree(d, c)
    f = c / f"{stream}.tprec"
    last = list(read_records(f))[-1]
    os.truncate(f, last.offset + 30)                 # inside the last record's payload
    if stream == "oak_frames":                        # what `toolpuppet replay` decodes
        assert main(["replay", str(c), "--fast", "--headless"]) == 0
        out = capsys.readouterr().out
        assert f"{f} cut short at byte offset {last.offset}, replayed up to the cut" in out
    src = open_source(f"oak://?replay={c}&rerun={'frames' if stream == 'oak_frames' else 'detections'}&speed=max")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src.start(RingBuffer())
        assert src.join(20)
    st = src.status()
    src.close()
    assert st.detail["truncated_at"] == last.offset and str(f) in st.last_error and st.errors == 1


def test_shipped_session_replays():
    if not SHIPPED.exists():
        pytest.skip("replay_logs/camera_rag not generated")
    size = sum(p.stat().st_size for p in SHIPPED.iterdir())
    assert size < 6_000_000
    # >= 10 s of detections at the camera's 30 fps; the frames of its first 0.2 s, rerun through the
    # depthai nodes, then the recorded detections: the same samples the live run produced
    recorded = recorded_samples(open_oak_session(SHIPPED))
    t = np.array([s.host_time_ns for s in recorded]) * 1e-9
    assert t[-1] - t[0] >= 10.0 and abs(1.0 / np.median(np.diff(t)) - 30.0) < 0.5
    assert len(list(iter_frames(open_oak_session(SHIPPED)))) == 6
    again = replay_oak(SHIPPED, "frames")
    assert len(again) == len(recorded) == len(replay_samples(SHIPPED)) and all(s.valid for s in again)
    assert all(a.same_as(b) for a, b in zip(recorded, again))


def test_calibration_recovers_known_camera_pose(tmp_path):
    cfg, frames = emulated_calibration_frames(0.8, fps=15, seed=2)
    wt = cfg.world_tag
    out = tmp_path / "calibration" / "camera_test.json"
    cal = calibrate_camera(frames=frames, world_tag_id=wt.tag_id, world_tag_size=wt.size, world_tag_position=wt.t,
                           world_tag_quat=matrix_to_quat(wt.R), out=out)
    assert np.linalg.norm(cal.t_world_cam - np.asarray(cfg.camera_eye)) <= 0.005
    assert np.degrees(rotation_angle(cal.R_world_cam, cfg.R_world_cam())) <= 0.5
    assert cal.frames_used >= 5 and cal.position_rms_m > 0 and math.isfinite(cal.rotation_rms_deg)
    assert "residual" in cal.report() and out.exists() and not out.with_name(out.name + ".tmp").exists()
    R, t, data = load_extrinsics(out)
    assert np.allclose(t, cal.t_world_cam) and data["residual"]["reprojection_rms_px"] < 1
    # the driver takes it
    drv = open_source(f"oak://?emulate=rag_wipe&extrinsics={out}")
    drv.open()
    assert np.allclose(drv.rig.t_world_cam, cal.t_world_cam)
    drv.close()


def test_calibration_without_the_world_tag_says_so():
    cfg, frames = emulated_calibration_frames(0.4, fps=10)
    with pytest.raises(SourceError, match="world tag 9"):
        calibrate_camera(frames=frames, world_tag_id=9, save=False)


def test_camera_replay_prints_no_depthai_usb_warning():
    """A replay needs no camera: depthai's "USB protocol not available" (printed where there is
    no USB, e.g. in a container) is not shown; the output is the replay's own two lines."""
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "DEPTHAI_LEVEL"}
    r = subprocess.run([sys.executable, "-m", "toolpuppet.app.cli", "replay", str(SHIPPED), "--fast", "--headless"],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0 and "USB protocol" not in r.stderr and "[depthai]" not in r.stderr, r.stderr
    assert len(r.stdout.splitlines()) == 2 and r.stdout.startswith(f"replay {SHIPPED}")
