"""The glfw window under Xvfb: opens, draws, closes; no driver thread is left behind."""

import os
import shutil
import subprocess
import sys
import textwrap
import threading
import time

import pytest

SCRIPT = textwrap.dedent("""
    import threading, sys
    from toolpuppet.app.viewer.app import Outputs, ViewOptions
    from toolpuppet.app.viewer.run import run_viewer
    lines = []
    outputs = Outputs(record=sys.argv[2], vmc=sys.argv[3]) if len(sys.argv) > 2 else None
    rc = run_viewer([("sim://hammer_strikes", "hammer")], frames=12, size=(320, 240),
                    screenshot=sys.argv[1], options=ViewOptions(ghost=False), outputs=outputs, out=lines.append)
    left = [t.name for t in threading.enumerate() if t.name.startswith("toolpuppet-")]
    print("RC", rc, "THREADS", left, "LINES", lines)
""")


def _udp_listener():
    import socket
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    return sock, f"127.0.0.1:{sock.getsockname()[1]}"


def _bundles(sock) -> list[bytes]:
    got = []
    try:
        while True:
            got.append(sock.recv(65536))
    except OSError:
        return got


def _xvfb():
    if os.environ.get("DISPLAY"):
        return None, os.environ["DISPLAY"]
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("no X server: DISPLAY is unset and Xvfb is not installed (apt-get install xvfb)")
    for n in range(91, 99):
        if os.path.exists(f"/tmp/.X11-unix/X{n}") or os.path.exists(f"/tmp/.X{n}-lock"):
            continue
        proc = subprocess.Popen([exe, f":{n}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(50):
            if os.path.exists(f"/tmp/.X11-unix/X{n}"):
                return proc, f":{n}"
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        proc.kill()
    pytest.skip("Xvfb would not start")


def test_window_opens_draws_and_closes_without_leaving_threads(tmp_path):
    proc, display = _xvfb()
    try:
        shot = tmp_path / "window.png"
        env = dict(os.environ, DISPLAY=display)
        r = subprocess.run([sys.executable, "-c", SCRIPT, str(shot)], env=env, capture_output=True, text=True, timeout=90)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "RC 0 THREADS []" in r.stdout, r.stdout + r.stderr[-2000:]
        from toolpuppet.app.viewer import load_png
        img = load_png(shot)
        assert img.shape == (240, 320, 3)
        assert img.std() > 10          # a scene, not a blank clear colour
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(5)


def test_viewer_closes_the_driver_thread_in_process():
    """Headless, in this process: after the run no toolpuppet driver thread is alive."""
    pytest.importorskip("moderngl")
    from toolpuppet.app.viewer.app import ViewOptions
    from toolpuppet.app.viewer.run import run_viewer
    try:
        rc = run_viewer([("sim://bat_swing", "bat")], headless=True, frames=3, size=(160, 120),
                        options=ViewOptions(ghost=False), hud=False, out=lambda *_: None)
    except Exception as e:
        if "EGL" in str(e) or "egl" in str(e):
            pytest.skip(f"no EGL: {e}")
        raise
    assert rc == 0
    assert not [t for t in threading.enumerate() if t.name.startswith("toolpuppet-") and t.is_alive()]


def test_window_records_the_source_and_streams_vmc(tmp_path):
    """`--record DIR --vmc HOST:PORT` in the window: a closed session of the source's samples that
    replays, and one VMC bundle per frame drawn."""
    from toolpuppet.drivers.session import read_manifest
    from toolpuppet.drivers.session_replay import replay_samples
    proc, display = _xvfb()
    sock, hostport = _udp_listener()
    try:
        take = tmp_path / "take"
        env = dict(os.environ, DISPLAY=display)
        r = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "w.png"), str(take), hostport], env=env,
                           capture_output=True, text=True, timeout=90)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "RC 0 THREADS []" in r.stdout and f"recorded {take}" in r.stdout, r.stdout + r.stderr[-2000:]
        assert read_manifest(take)["closed"] is True
        assert len(replay_samples(take)) > 5
        bundles = _bundles(sock)
        assert len(bundles) >= 10 and all(b.startswith(b"#bundle") for b in bundles)
    finally:
        sock.close()
        if proc is not None:
            proc.terminate()
            proc.wait(5)


def test_recording_key_stops_the_take_and_starts_the_next(tmp_path):
    """Key C (Viewer.toggle_recording): a take started from the start with Outputs(record=DIR)
    stops, the next starts while the source runs (DIR-2), and closing the viewer closes it; both
    are complete sessions that replay."""
    pytest.importorskip("moderngl")
    from toolpuppet.app.viewer.app import Outputs, ViewOptions, Viewer
    from toolpuppet.app.viewer.gl import headless_context
    from toolpuppet.drivers.session import read_manifest
    from toolpuppet.drivers.session_replay import replay_samples
    try:
        ctx = headless_context()
    except Exception as e:
        pytest.skip(f"no EGL: {e}")
    take = tmp_path / "take"
    lines = []
    v = Viewer(ctx, (160, 120), [("sim://bat_swing", "bat")], options=ViewOptions(ghost=False), hud=True,
               outputs=Outputs(record=str(take)), out=lines.append)
    try:
        def run(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                v.frame()
                time.sleep(1 / 60)
        run(0.3)
        assert v.takes.active and v.takes.dir == str(take)
        v.toggle_recording()
        assert not v.takes.active and read_manifest(take)["closed"] is True
        run(0.2)
        v.toggle_recording()
        assert v.takes.dir == f"{take}-2"
        run(0.3)
    finally:
        v.close()
        ctx.release()
    assert lines == [f"recording into {take}", f"recorded {take}", f"recording into {take}-2", f"recorded {take}-2"]
    for d in (take, tmp_path / "take-2"):
        assert read_manifest(d)["closed"] is True and len(replay_samples(d)) > 10
