"""`toolpuppet replay`: every shipped session through the same parser and core, with the core's
quality bars; resampling; --from/--to; determinism; a SIGKILLed recording; the command line."""

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.cli import main
from toolpuppet.app.replay import Progress, replay_session, resample, run_replay
from toolpuppet.core.errors import ToolpuppetError
from toolpuppet.core.quality import frame_metrics
from toolpuppet.drivers.session import read_manifest
from toolpuppet.drivers.session_replay import replay_samples

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "replay_logs"
SESSIONS = sorted(p.parent.name for p in LOGS.glob("*/manifest.json"))


def test_the_serial_session_is_shipped_and_small():
    assert "serial_hammer" in SESSIONS
    size = sum(f.stat().st_size for f in (LOGS / "serial_hammer").iterdir())
    assert size < 1 << 20
    assert read_manifest(LOGS / "serial_hammer")["streams"][0]["kind"] == "serial-bytes"


@pytest.fixture(scope="module", params=SESSIONS)
def shipped(request):
    try:
        return replay_session(LOGS / request.param)
    except ToolpuppetError as e:
        if "no replayable stream" in str(e):
            pytest.skip(f"{request.param}: replay:// does not decode this stream kind yet ({e})")
        raise


def test_shipped_session_meets_the_quality_bars(shipped):
    pose = shipped.pose
    assert len(pose) >= 2 and shipped.rate > 0      # (camera_rag: 6 frames through the host nodes, then detections)
    m = frame_metrics(pose, 1.0 / shipped.rate)
    assert np.all(np.isfinite(pose.positions)) and np.all(np.isfinite(pose.world_matrices))
    assert np.nanmax(m["hand_pos_err"]) <= 1e-3                  # hands on the grip: 1 mm
    assert np.degrees(np.nanmax(m["hand_ang_err"])) <= 1.0       # and 1 degree
    assert m["foot_skate"].max() <= 1e-3                         # feet planted
    assert np.all(m["com_margin"] > 0.0)                         # COM inside the support polygon
    assert m["limit_count"].sum() == 0


def test_shipped_session_frames_cover_the_samples(shipped):
    f = shipped.frames
    if f.stream.get("kind") == "can-frames":
        from toolpuppet.drivers.can_log import replay_can_samples
        samples, _ = replay_can_samples(f.directory)
    else:
        samples = replay_samples(f.directory)
    assert f.samples == len(samples)
    span = (samples[-1].host_time_ns - samples[0].host_time_ns) * 1e-9
    assert abs(f.t[-1] - span) <= 1.0 / f.rate
    np.testing.assert_allclose(np.diff(f.t), 1.0 / f.rate, atol=1e-9)


def test_serial_session_rate_and_health():
    rep = replay_session(LOGS / "serial_hammer")
    assert rep.rate == 100.0 and rep.tool == "hammer"
    assert rep.frames.parser_errors > 0            # recorded with corrupt packets: counted, survived
    assert rep.frames.device_drops > 0             # and dropouts: gaps in the sample times
    assert rep.pose.valid.mean() > 0.95


def test_resample_is_exact_for_linear_motion_and_flags_gaps():
    rate = 40.0
    ts = np.r_[np.arange(0, 1.0, 0.01), np.arange(1.5, 2.0, 0.01)]        # a 0.5 s hole
    pos = np.stack([ts, 2 * ts, np.zeros_like(ts)], 1)
    ang = 0.3 * ts
    quat = np.stack([np.zeros_like(ts), np.zeros_like(ts), np.sin(ang / 2), np.cos(ang / 2)], 1)
    ok = np.ones(len(ts), bool)
    ok[10] = False
    t, p, q, valid = resample(ts, pos, quat, ok, rate)
    np.testing.assert_allclose(np.diff(t), 1 / rate)
    np.testing.assert_allclose(p[:, 0], t, atol=1e-12)
    np.testing.assert_allclose(2 * np.arctan2(q[:, 2], q[:, 3]), 0.3 * t, atol=1e-9)
    hole = (t > 0.99 + 0.5 / rate + 1e-9) & (t < 1.5)
    assert not valid[hole].any() and valid[~hole].all()


def test_from_to_selects_seconds_from_the_session_start():
    rep = replay_session(LOGS / "serial_hammer", t_from=2.0, t_to=3.5)
    assert rep.t[0] == pytest.approx(2.0) and rep.t[-1] == pytest.approx(3.5)
    assert len(rep.pose) == 151
    with pytest.raises(ToolpuppetError, match="no frames"):
        replay_session(LOGS / "serial_hammer", t_from=500.0)


def test_two_replays_give_byte_identical_exports(tmp_path):
    outs = []
    for k in range(2):
        d = tmp_path / f"run{k}"
        paths = [str(d / f"s.{ext}") for ext in ("bvh", "glb", "csv", "npz")]
        assert run_replay(str(LOGS / "serial_hammer"), headless=True, exports=paths, out=lambda s: None) == 0
        outs.append([Path(p).read_bytes() for p in paths])
    for a, b in zip(*outs):
        assert len(a) > 1000 and a == b


def test_csv_header_and_rows(tmp_path):
    rep = replay_session(LOGS / "serial_hammer", t_to=1.0)
    from toolpuppet.app.replay import export
    export(rep, tmp_path / "a.csv")
    lines = (tmp_path / "a.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert head[:9] == ["t", "valid", "tool_x", "tool_y", "tool_z", "tool_qx", "tool_qy", "tool_qz", "tool_qw"]
    blend, posture = list(rep.pose.blend), list(rep.pose.posture)
    assert head[9:9 + len(blend) + len(posture)] == blend + posture
    assert head[-3:] == ["r_toe_x", "r_toe_y", "r_toe_z"] and len(head) == 9 + len(blend) + len(posture) + 3 * 24
    assert len(lines) == 1 + len(rep.pose)
    vals = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(vals[:, 0], rep.t, atol=1e-6)
    j = head.index("r_hand_x")
    np.testing.assert_allclose(vals[:, j:j + 3], rep.pose.position("r_hand"), atol=1e-6)
    export(rep, tmp_path / "a.npz")
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["positions"], rep.pose.positions)
        assert list(z["joint_names"]) == list(rep.pose.skeleton.names)


def test_progress_bar_draws_to_100_percent():
    s = io.StringIO()
    bar = Progress(1000, "animate", stream=s, enabled=True)
    for _ in range(10):
        bar.update(100)
    bar.close()
    assert "100% 1000/1000 frames" in s.getvalue()
    assert not Progress(10**6, "x", stream=io.StringIO()).enabled      # not a terminal: no bar


def test_cli_replay_exports_and_errors(tmp_path, capsys):
    out = tmp_path / "a.bvh"
    assert main(["replay", str(LOGS / "serial_hammer"), "--headless", "--to", "1", "--export", str(out)]) == 0
    assert out.exists() and "wrote" in capsys.readouterr().out
    assert main(["replay", str(LOGS / "serial_hammer"), "--export", str(tmp_path / "a.fbx")]) == 2
    assert "unknown extension" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "nothing")]) == 2
    assert "not a recorded session" in capsys.readouterr().err
    assert main(["replay", str(LOGS / "serial_hammer"), "--vmc", "localhost:notaport"]) == 2
    assert "port must be a number" in capsys.readouterr().err


def test_video_without_the_tools_says_what_is_missing(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))                         # no ffmpeg on this PATH
    assert main(["replay", str(LOGS / "serial_hammer"), "--video", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err
    assert "--video needs" in err and not (tmp_path / "a.mp4").exists()


def test_sigkilled_recording_replays_up_to_its_last_half_second(tmp_path):
    d = tmp_path / "killed"
    cmd = [sys.executable, "-m", "toolpuppet.app.cli", "live", "--source", "sim://hammer?rate=100",
           "--tool", "hammer", "--seconds", "60", "--record", str(d)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 30
        while not (d / "manifest.json").exists() and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(2.5)
        kill_ns = time.monotonic_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert read_manifest(d)["closed"] is False
    samples = replay_samples(d)
    assert len(samples) > 100
    assert (kill_ns - samples[-1].host_time_ns) * 1e-9 <= 0.5       # CLOCK_MONOTONIC is system-wide
    rep = replay_session(d)
    assert np.all(np.isfinite(rep.pose.positions)) and len(rep.pose) > 100


def test_video_renders_headless_at_the_session_rate(tmp_path):
    import shutil
    if shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None:
        pytest.skip("ffmpeg is not installed")
    try:
        from toolpuppet.app.viewer import SceneRenderer
        SceneRenderer.headless((64, 48)).ctx.release()
    except Exception as e:
        pytest.skip(f"no headless GL here: {e}")
    out = tmp_path / "a.mp4"
    assert run_replay(str(LOGS / "serial_hammer"), headless=True, t_to=0.3, video=str(out), out=lambda s: None) == 0
    r = subprocess.run(["ffprobe", "-v", "error", "-show_entries", "stream=r_frame_rate,nb_frames", "-of", "csv=p=0",
                        str(out)], capture_output=True, text=True)
    assert r.stdout.strip() == "100/1,31"


@pytest.mark.parametrize("uri", ["replay://{}?speed=max", "can://log/{}?speed=max"])
def test_a_fast_replay_says_how_long_ago_it_gave_its_last_sample(uri):
    """speed=max keeps the recording's host times (another boot's clock): the status age is
    counted from when the replay emitted the sample, never "−1,824,124 ms ago"."""
    from toolpuppet.drivers.ring import RingBuffer
    from toolpuppet.drivers.uri import open_source

    t0 = time.monotonic()
    src = open_source(uri.format(LOGS / ("can_drill" if uri.startswith("can") else "serial_hammer")))
    src.start(RingBuffer(1 << 16))
    try:
        assert src.join(30.0)
        age = src.status().last_sample_age_s
    finally:
        src.close()
    assert 0.0 <= age <= time.monotonic() - t0
