"""--report DIR: the quality table (blend+IK beside IK-only, input health) and the PNG plots."""

import json
from pathlib import Path

import pytest

from toolpuppet.app import report as report_mod
from toolpuppet.app.replay import baseline_pose, replay_session

LOGS = Path(__file__).resolve().parents[1] / "replay_logs"


@pytest.fixture(scope="module")
def rep():
    r = replay_session(LOGS / "serial_hammer", t_to=2.0)
    return r, baseline_pose(r)


def test_report_table_json_and_plots(tmp_path, rep):
    pytest.importorskip("matplotlib")
    r, base = rep
    lines = report_mod.write_report(tmp_path, r, base)
    text = (tmp_path / "quality.txt").read_text()
    for s in ("blend+IK", "IK-only", "hand position error, max", "joint-limit violations", "COM margin, min",
              "foot skate, max", "joint jerk, p95", "elbow flips", "invalid frames", "parser errors", "dropped"):
        assert s in text
    data = json.loads((tmp_path / "quality.json").read_text())
    assert data["metrics"]["blend+IK"]["hand_pos_err_max_mm"] <= 1.0
    assert data["metrics"]["IK-only"]["limit_violations"] > data["metrics"]["blend+IK"]["limit_violations"]
    assert data["session"]["frames"] == len(r.pose) and data["session"]["parser_errors"] >= 0
    for name in report_mod.PLOTS:
        b = (tmp_path / name).read_bytes()
        assert b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) > 10_000
    assert any("wrote" in line and "params.png" in line for line in lines)


def test_report_without_matplotlib_writes_the_table_and_says_so(tmp_path, rep, monkeypatch):
    monkeypatch.setattr(report_mod, "have_matplotlib", lambda: False)
    lines = report_mod.write_report(tmp_path, *rep)
    assert (tmp_path / "quality.txt").exists() and not (tmp_path / "params.png").exists()
    assert any("pip install 'toolpuppet[report]'" in line for line in lines)
    assert report_mod.check_report_tools() == [report_mod.MISSING_MATPLOTLIB]
