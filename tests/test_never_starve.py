"""Drivers that never starve (#12): the frame loop holds the GIL 300 ms at a time while a serial IMU
and a CAN rig stream from emulators in other processes; with the device I/O in its own process
(drivers.io_process) no sample is lost, the links stay up, no heartbeat times out, and the
recordings made on the I/O side hold every sample too."""

import contextlib
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from toolpuppet.drivers import RingBuffer, open_source
from toolpuppet.drivers.io_process import ProcessDriver
from toolpuppet.drivers.session import Recorder, read_manifest
from toolpuppet.drivers.session_replay import replay_samples

BUSY_S = 0.3


def spawn_emulator(args, ready: str):
    """An emulator CLI in its own process; returns (process, the line that says it is ready).

    Ctrl-C (SIGINT) reaches it as at a terminal even where the suite runs as a background job of a
    shell without job control, whose children start with SIGINT ignored."""
    p = subprocess.Popen([sys.executable, "-c", "import signal, sys; signal.signal(signal.SIGINT, "
                          "signal.default_int_handler); from toolpuppet.app.cli import main; "
                          "sys.exit(main(sys.argv[1:]))", "emulate", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in p.stdout:
        lines.append(line)
        if ready in line:
            return p, line
    p.wait(5)
    raise AssertionError("emulator did not start: " + "".join(lines))


def slow_frame() -> None:
    """A deliberately slow pure-Python frame; with a 300 ms switch interval it keeps the GIL
    from every other thread of this process for the whole frame."""
    end = time.perf_counter() + BUSY_S
    x = 0
    while time.perf_counter() < end:
        x += 1


@pytest.fixture
def gil_held_per_frame():
    old = sys.getswitchinterval()
    sys.setswitchinterval(BUSY_S)
    yield
    sys.setswitchinterval(old)


@contextlib.contextmanager
def niced(step: int = 5):
    """This busy thread niced (the emulators and I/O processes started before keep their
    priority): what is judged is the GIL, not the CPU share of a loop a real render loop, waiting
    for vsync, would not take from them on a shared 2-core machine."""
    os.nice(step)
    try:
        yield
    finally:
        try:
            os.nice(-step)
        except PermissionError:      # only root may lower it again; the rest of this file runs niced
            pass


def test_slow_frames_starve_no_driver(tmp_path, gil_held_per_frame):
    can_emu, line = spawn_emulator(["can", "--link", str(tmp_path / "slcan"), "--heartbeat-ms", "300"], "connect with")
    can_uri = re.search(r"'(can://[^']+)'", line).group(1)
    imu_emu, _ = spawn_emulator(["serial", "--protocol", "bno08x-rvc", "--link", str(tmp_path / "imu"),
                                 ], "try:")
    drivers = {"can": open_source(can_uri, io="process"),
               "imu": open_source(f"serial://{tmp_path / 'imu'}?protocol=bno08x-rvc", io="process")}
    assert all(isinstance(d, ProcessDriver) for d in drivers.values())
    rings = {k: RingBuffer(1 << 14) for k in drivers}
    recs = {k: Recorder(tmp_path / f"take-{k}", source_uri=d.name) for k, d in drivers.items()}
    got = {k: 0 for k in drivers}
    states = set()
    try:
        for k, d in drivers.items():
            d.record_to(recs[k])
            d.start(rings[k])
        end = time.monotonic() + 2.0
        while time.monotonic() < end and not all(r.written for r in rings.values()):
            time.sleep(0.01)
        first = {k: r.written for k, r in rings.items()}
        t0 = time.monotonic()
        with niced():
            for _ in range(12):                          # 12 frames of 300 ms: 3.6 s of starved GIL
                slow_frame()
                for k, d in drivers.items():
                    got[k] += len(rings[k].read_new())
                    states.add(d.status().state)
        span = time.monotonic() - t0
        st = {k: d.status() for k, d in drivers.items()}
        can_emu.send_signal(signal.SIGINT)               # Ctrl-C: the emulator prints what it sent
        can_out = can_emu.communicate(timeout=20)[0]
        time.sleep(0.3)
        final = drivers["can"].status().detail           # everything it sent has been read
    finally:
        for d in drivers.values():
            d.close()
        for r in recs.values():
            r.close()
        for p in (can_emu, imu_emu):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.communicate(timeout=20)
                except subprocess.TimeoutExpired:     # a failed run leaves no emulator behind
                    p.kill()
                    p.communicate()

    assert states == {"connected"}, (states, str({k: s.line() for k, s in st.items()}))
    for k, s in st.items():
        assert s.connected and s.reconnects == 0 and s.ring_drops == 0 and s.errors == 0, s.line()
        # streaming all along (loss is judged by counters below; the rate on this shared machine
        # depends on its load, not on the frame loop; with io=thread the CAN link gets ~1 %)
        assert rings[k].written - first[k] >= 0.3 * 100 * span, (k, rings[k].written - first[k], span)
    # serial: the IMU's frame counter has no gap (a gap is a lost frame); every sample was read
    assert st["imu"].device_drops == 0, st["imu"].line()
    # CAN: every position frame the rig sent was received, no heartbeat timed out
    c = st["can"].detail
    sent = int(re.search(r"sent (\d+) position frames", can_out).group(1))
    n = len(c["nodes"])
    assert sent - 2 * n <= final["tpdo"] <= sent, (final["tpdo"], sent)   # (≤ 2 SYNCs' replies lost as the pty closed)
    assert c["lost_nodes"] == [] and c["recoveries"] == 0, str(c["problems"])
    # (a joint vector needs the four replies to one SYNC within 50 ms: on this shared machine the
    # emulator process itself is late at times, under a load of 15 for a fifth of the SYNCs, so
    # the vector count is judged loosely; with io=thread it is ~1 %)
    assert c["groups"] >= 0.6 * c["sync_sent"], str({k: v for k, v in c.items() if k != "nodes"})
    # the recordings (written by the I/O process) replay every sample the app received, the same
    for k in drivers:
        m = read_manifest(tmp_path / f"take-{k}")
        assert m["closed"] and m["streams"] and all(e["dropped"] == 0 for e in m["streams"]), m["streams"]
        live = rings[k].written
        replayed = len(replay_samples(tmp_path / f"take-{k}"))
        assert abs(replayed - live) <= 2, (k, replayed, live)


def test_io_process_errors_are_one_line_and_a_dead_child_is_disconnected(tmp_path):
    from toolpuppet.app.emulate_serial import SerialEmulator
    from toolpuppet.drivers.base import SourceError

    with pytest.raises(SourceError, match="io='fork'"):
        open_source("serial:///dev/x?protocol=bno08x-rvc&io=fork")
    assert not isinstance(open_source("serial:///dev/x?protocol=bno08x-rvc&io=thread", io="process"), ProcessDriver)
    assert not isinstance(open_source("can://virtual/x?rig=drill_rail", io="process"), ProcessDriver)
    missing = open_source(f"serial://{tmp_path / 'none'}?protocol=bno08x-rvc", io="process")
    with pytest.raises(SourceError) as e:
        missing.open()                           # the child's open error, as the thread driver words it
    assert str(tmp_path / "none") in str(e.value) and "Traceback" not in str(e.value)
    missing.close()

    emu = SerialEmulator("bno08x-rvc", "hammer")
    drv = open_source(f"serial://{emu.start()}?protocol=bno08x-rvc", io="process")
    ring = RingBuffer(1024)
    try:
        drv.start(ring)
        end = time.monotonic() + 10
        while time.monotonic() < end and ring.written < 20:
            time.sleep(0.02)
        assert ring.written >= 20 and drv.status().connected and drv.running
        drv._proc.kill()                         # the I/O process dies: the app is told, and keeps running
        drv._proc.join(5)
        st = drv.status()
        assert st.state == "disconnected" and "I/O process exited" in st.last_error and not drv.running
    finally:
        drv.close()
        emu.close()
    assert drv.status().state == "closed"


def test_a_profile_with_expressions_reaches_the_io_process():
    """`rag`'s posture expressions compile to closures, which do not pickle: the I/O process gets
    what drivers read of a profile (its tool kind and extras) and builds the same pivot model."""
    from toolpuppet.app.emulate_serial import SerialEmulator
    from toolpuppet.app.profiles import load_profile
    from toolpuppet.drivers.pivot import pivot_for_profile

    profile = load_profile("rag")
    emu = SerialEmulator("bno08x-rvc", "rag")
    uri = f"serial://{emu.start()}?protocol=bno08x-rvc"
    drv = open_source(uri, profile=profile, io="process")
    ring = RingBuffer(1024)
    try:
        drv.start(ring)
        end = time.monotonic() + 10
        while time.monotonic() < end and ring.written < 20:
            time.sleep(0.02)
        got = ring.read_new()
    finally:
        drv.close()
        emu.close()
    assert len(got) >= 20 and drv.context["profile"].tool.kind == profile.tool.kind
    same = open_source(uri, profile=profile)                 # the thread driver, built from the profile
    assert pivot_for_profile(drv.context["profile"]).as_dict() == same.decoder.pivot.as_dict()
