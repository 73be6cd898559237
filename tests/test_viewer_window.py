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
    from toolpuppet.app.viewer.app import ViewOptions, run_viewer
    lines = []
    rc = run_viewer([("sim://hammer_strikes", "hammer")], frames=12, size=(320, 240),
                    screenshot=sys.argv[1], options=ViewOptions(ghost=False), out=lines.append)
    left = [t.name for t in threading.enumerate() if t.name.startswith("toolpuppet-")]
    print("RC", rc, "THREADS", left, "LINES", lines)
""")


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
    from toolpuppet.app.viewer.app import ViewOptions, run_viewer
    try:
        rc = run_viewer([("sim://bat_swing", "bat")], headless=True, frames=3, size=(160, 120),
                        options=ViewOptions(ghost=False), hud=False, out=lambda *_: None)
    except Exception as e:
        if "EGL" in str(e) or "egl" in str(e):
            pytest.skip(f"no EGL: {e}")
        raise
    assert rc == 0
    assert not [t for t in threading.enumerate() if t.name.startswith("toolpuppet-") and t.is_alive()]
