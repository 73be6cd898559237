"""SLCAN (Lawicel ASCII) on a pseudo-terminal: python-can's slcan interface ↔ the emulator's adapter."""

import os
import subprocess
import sys
import time


from toolpuppet.app.emulate_can import CanRigEmulator
from toolpuppet.drivers import RingBuffer, open_source

from can_helpers import capture_groups, pose_errors
from polling import wait_for


def test_slcan_pty_end_to_end_unplug_replug(tmp_path):
    link = str(tmp_path / "ttySLCAN")
    emu = CanRigEmulator("drill_rail", "drill", transport="slcan", link=link, speed=2.0)
    uri = emu.start()
    assert uri.startswith(f"can://slcan/{link}?bitrate=500000")
    drv = open_source(uri + "&retry_max=0.2")
    groups = capture_groups(drv)
    ring = RingBuffer(4096)
    try:
        drv.start(ring)
        assert wait_for(lambda: drv.status().samples >= 50, 5.0), drv.status().line()
        port = emu._port
        assert port.bitrate == 500_000 and port.opened and "O" in port.commands     # S6, O from python-can
        samples = ring.read_new()
        pe, ae = pose_errors(emu, samples, groups)
        assert len(pe) >= 50 and pe.max() <= 0.5e-3 and ae.max() <= 0.1
        # the adapter is unplugged: the port vanishes; the driver keeps retrying, then comes back
        emu.unplug()
        assert wait_for(lambda: drv.status().state == "disconnected", 2.0), drv.status().line()
        n = drv.status().samples
        time.sleep(0.5)
        assert drv.status().samples <= n + 1                       # (an invalid sample at most)
        emu.replug()
        assert wait_for(lambda: drv.status().samples > n + 20 and drv.status().state == "connected", 5.0), \
            drv.status().line()
        st = drv.status()
        assert st.reconnects >= 1 and st.detail["vanished"] >= 1 and st.detail["open_failures"] >= 1
        assert drv.running
    finally:
        drv.close()
        emu.close()


def test_slcan_emulator_in_a_separate_process(tmp_path):
    link = str(tmp_path / "ttyCAN0")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "toolpuppet.app.emulate_can", "--rig", "measuring_arm6",
                             "--motion", "hammer", "--link", link, "--seconds", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = []
        while not any("connect with" in s for s in lines):
            line = proc.stdout.readline()
            assert line, "emulator exited: " + "".join(lines)
            lines.append(line)
        uri = lines[-1].split("'")[1]
        assert uri.startswith(f"can://slcan/{link}?") and "rig=measuring_arm6" in uri
        drv = open_source(uri)
        ring = RingBuffer(4096)
        try:
            drv.start(ring)
            assert wait_for(lambda: drv.status().samples >= 100, 8.0), drv.status().line()
            st = drv.status()
            d = st.detail
            assert st.errors == 0 and d["lost_nodes"] == [] and d["groups"] >= 90, {k: d[k] for k in ("groups", "incomplete", "replaced", "sync_late", "frames")}
            s = ring.latest()
            assert s.valid and 0.0 < s.position[2] < 2.0
        finally:
            drv.close()
    finally:
        proc.terminate()
        proc.wait(5)
