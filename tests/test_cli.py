"""The command line: what a user types, what they see, exit codes."""

import subprocess
import sys

from toolpuppet.app.cli import main


def test_quality_prints_both_columns(capsys):
    assert main(["quality", "--tool", "bat", "--seconds", "1"]) == 0
    out = capsys.readouterr().out
    assert "blend+IK" in out and "IK-only" in out and "COM margin, min" in out


def test_unknown_tool_and_motion_are_clear_errors(capsys):
    assert main(["quality", "--tool", "chainsaw"]) == 2
    assert "no tool profile named 'chainsaw'" in capsys.readouterr().err
    assert main(["quality", "--tool", "bat", "--motion", "juggle"]) == 2
    assert "unknown motion 'juggle'" in capsys.readouterr().err


def test_live_runs_the_simulator_and_reports_status(capsys):
    assert main(["live", "--console", "--source", "sim://bat_swing", "--tool", "bat", "--seconds", "1.2"]) == 0
    out = capsys.readouterr().out
    assert "sim://bat_swing: connected" in out and "hand error" in out


def test_bad_source_uri_lists_the_valid_ones(capsys):
    assert main(["live", "--source", "usb://x", "--tool", "bat", "--seconds", "0.5"]) == 2
    captured = capsys.readouterr()
    assert "serial://" in captured.out + captured.err


def test_console_script_is_installed():
    r = subprocess.run([sys.executable, "-m", "toolpuppet.app.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "quality" in r.stdout and "live" in r.stdout


def test_demo_without_any_opengl_falls_back_to_the_quality_table(capsys, monkeypatch):
    import toolpuppet.app.cli as cli

    def no_gl(*a, **k):
        raise RuntimeError("eglGetDisplay failed")

    monkeypatch.setattr(cli, "_view", no_gl)
    assert main(["demo", "--tool", "bat"]) == 0
    captured = capsys.readouterr()
    assert "libegl1" in captured.err and "blend+IK" in captured.out


def test_emulate_can_session_records_a_replayable_session_with_its_faults(tmp_path, capsys):
    """`emulate can --session DIR`: the lab-bus faults go over python-can's virtual bus into the
    can:// driver's recorder, and the session replays (how replay_logs/can_drill was made)."""
    d = tmp_path / "can_take"
    assert main(["emulate", "can", "--session", str(d), "--seconds", "2"]) == 0
    out = capsys.readouterr().out
    assert "needs 4..8 bytes, has 2" in out and "heartbeat lost" in out and "heartbeat back" in out
    assert (d / "manifest.json").exists() and (d / "can.log").stat().st_size > 0
    assert main(["replay", str(d), "--headless", "--fast"]) == 0
    assert "hand position error max 0.00 mm" in capsys.readouterr().out
