"""Encoder zeroing (`can-zero`): the home counts go into the rig file, atomically, layout kept."""

import shutil

import numpy as np

from toolpuppet.app.calibrate_can import can_zero, set_zeros_in_text
from toolpuppet.app.emulate_can import CanRigEmulator
from toolpuppet.core.rig import rig_fk
from toolpuppet.drivers import RingBuffer, open_source
from toolpuppet.drivers.rigs import RIGS_DIR, load_rig

from can_helpers import channel_name
from polling import wait_for


def test_set_zeros_keeps_comments_and_layout():
    text = (RIGS_DIR / "drill_rail.toml").read_text()
    new = set_zeros_in_text(text, [11, 22, 33, 44])
    rig, _, _ = load_rig("drill_rail")
    from toolpuppet.drivers.rigs import rig_from_text
    r2 = rig_from_text(new)
    assert [j.zero for j in r2.joints] == [11, 22, 33, 44]
    old_lines, new_lines = text.splitlines(), new.splitlines()
    assert len(old_lines) == len(new_lines)
    changed = [(a, b) for a, b in zip(old_lines, new_lines) if a != b]
    assert len(changed) == 4 and all(a.startswith("zero =") and b.startswith("zero =") for a, b in changed)
    # a joint without a zero line gets one after its node line
    stripped = "\n".join(l for l in text.splitlines() if not l.startswith("zero =")) + "\n"
    r3 = rig_from_text(set_zeros_in_text(stripped, [1, 2, 3, 4]))
    assert [j.zero for j in r3.joints] == [1, 2, 3, 4]


def test_can_zero_records_home_counts(tmp_path):
    truth, _, _ = load_rig("drill_rail")
    wrong = tmp_path / "rail.toml"
    wrong.write_text(set_zeros_in_text((RIGS_DIR / "drill_rail.toml").read_text(), [0, 0, 0, 0]))
    emu = CanRigEmulator("drill_rail", "home", channel=channel_name("zero"))   # the true rig, held at home
    uri = emu.start()
    uri = uri.split("?")[0] + "?heartbeat_ms=100"
    lines = []
    try:
        assert can_zero(uri, str(wrong), samples=10, out=lines.append) == 0, lines
        rig, _, _ = load_rig(wrong)
        assert [j.zero for j in rig.joints] == [j.zero for j in truth.joints]
        assert "home pose recorded" in lines[-1]
        assert not list(tmp_path.glob(".*tmp"))                       # no temporary left behind
        # provenance, as every calibration write has it; a second run replaces it, not adds one
        import tomllib
        prov = tomllib.loads(wrong.read_text())["provenance"]["can_zero"]
        assert prov["source"].startswith("can://virtual/") and prov["samples"] == 10 and prov["when"]
        assert can_zero(uri, str(wrong), samples=12, out=lines.append) == 0, lines
        text = wrong.read_text()
        assert text.count("[provenance.can_zero]") == 1 and tomllib.loads(text)["provenance"]["can_zero"]["samples"] == 12
        # the zeroed file now reads the home pose
        drv = open_source(f"{uri}&rig={wrong}")
        ring = RingBuffer(256)
        drv.start(ring)
        try:
            assert wait_for(lambda: ring.latest() is not None and ring.latest().valid, 3.0)
            p, q = rig_fk(truth, truth.home)
            assert np.allclose(ring.latest().position, p, atol=1e-9)
        finally:
            drv.close()
    finally:
        emu.close()


def test_can_zero_refuses_a_moving_rig_and_silence(tmp_path):
    f = tmp_path / "rail.toml"
    shutil.copy(RIGS_DIR / "drill_rail.toml", f)
    before = f.read_text()
    emu = CanRigEmulator("drill_rail", "drill", channel=channel_name("zero-moving"), speed=5.0)
    uri = emu.start().split("?")[0]
    lines = []
    try:
        assert can_zero(uri, str(f), samples=30, out=lines.append) == 1
        assert "moved while zeroing" in lines[-1] and "feed" in lines[-1]
    finally:
        emu.close()
    lines.clear()
    assert can_zero(f"can://virtual/{channel_name('nobody')}", str(f), samples=5, timeout=0.5,
                    out=lines.append) == 1
    assert "only 0 of 5" in lines[-1]
    assert can_zero("can://nosuch/x", str(f), out=lines.append) == 2
    assert f.read_text() == before
