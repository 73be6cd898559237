"""Driver benchmarks (prints figures; not a test).

    .venv/bin/python bench/bench_drivers.py
    .venv/bin/python bench/bench_drivers.py --starve     # only 3.

1. Parser throughput, bytes/s, and as a multiple of the device's data rate (target ≥ 100×):
   WitMotion at 200 Hz of time+accel+gyro+angle+quat (55 B/sample = 11 kB/s), BNO08x RVC at
   100 Hz (19 B = 1.9 kB/s). Also the full decoder (parser → orientation → pivot → ToolSample).
2. Latency from a frame's bytes reaching the pty to its sample in the ring buffer, p50/p99
   (target p99 ≤ 2 ms), for both protocols through the real serial:// driver.
3. Starved frames (issue #12): a BNO08x IMU and the drill rail's four CAN encoders stream from
   emulators in their own processes while this process runs 300 ms pure-Python frames with the
   GIL held for each (switch interval 300 ms); the drivers' I/O on a thread, then in its own
   process (as `live` runs it): samples received per second of the device's rate, heartbeat
   losses, disconnects.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import time
import tty

import numpy as np

from toolpuppet.app.emulate_serial import SerialEmulator, bno_frame, wit_words
from toolpuppet.drivers import witmotion as wit
from toolpuppet.drivers.bno08x_rvc import Bno08xRvcParser
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.serial_decoder import Bno08xRvcDecoder, WitMotionDecoder
from toolpuppet.drivers.uri import open_source

WIT_RATE = 200 * 55          # bytes/s at 200 Hz, 5 packets per sample
BNO_RATE = 100 * 19


def wit_stream(n_groups: int) -> bytes:
    emu = SerialEmulator("witmotion", "bat_swing", state={0x02: 0x020F, 0x03: 0x0B, 0x04: 0x06})
    emu.regs = dict(emu.saved)
    return b"".join(emu._wit_group(k / 200.0, 0) for k in range(n_groups))


def bno_stream(n: int) -> bytes:
    emu = SerialEmulator("bno08x-rvc", "bat_swing")
    return b"".join(emu._bno_frame(k, k / 100.0, 0) for k in range(n))


def throughput(name, make_parser, data, device_rate, chunk=64):
    chunks = [data[i:i + chunk] for i in range(0, len(data), chunk)]
    best = 0.0
    for _ in range(3):
        p = make_parser()
        t0 = time.perf_counter()
        for c in chunks:
            p.feed(c) if not hasattr(p, "protocol") else p.feed(c, 0)
        dt = time.perf_counter() - t0
        best = max(best, len(data) / dt)
    print(f"  {name:<34} {best / 1e6:7.2f} MB/s  = {best / device_rate:8.0f} × the device's data rate")


def latency(protocol: str, n: int = 400, rate: float = 100.0):
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    q = "&baud=115200" if protocol == "witmotion" else ""
    drv = open_source(f"serial://{path}?protocol={protocol}{q}")
    ring = RingBuffer(4096)
    arrived = {}
    drv.on_sample = lambda s: arrived.setdefault(s.seq, time.monotonic_ns())   # right after the ring push
    drv.start(ring)
    sent = []
    time.sleep(0.1)
    for k in range(n):
        if protocol == "witmotion":
            frame = wit_words(0x59, 32767, 0, 0, 0)
        else:
            frame = bno_frame(k, 0.0, 0.0, 0.0, (0, 0, 1000))
        t = time.monotonic_ns()
        os.write(master, frame)
        sent.append(t)
        time.sleep(1.0 / rate)
    time.sleep(0.1)
    drv.close()
    os.close(master)
    os.close(slave)
    if protocol == "witmotion":
        lat = [arrived[k] - sent[k] for k in range(n) if k in arrived]
    else:
        lat = [arrived[k] - sent[k] for k in range(n) if k in arrived]
    lat = np.array(lat) * 1e-6
    print(f"  {protocol:<12} {len(lat)}/{n} samples   p50 {np.percentile(lat, 50):.3f} ms   "
          f"p99 {np.percentile(lat, 99):.3f} ms   max {lat.max():.3f} ms")


def _emulator(args: list[str], ready: str):
    p = subprocess.Popen([sys.executable, "-c", "import sys; from toolpuppet.app.cli import main; "
                          "sys.exit(main(sys.argv[1:]))", "emulate", *args], stdout=subprocess.PIPE, text=True)
    for line in p.stdout:
        if ready in line:
            return p, line
    raise RuntimeError("emulator did not start")


def starved(io: str, frames: int = 20, busy_s: float = 0.3) -> None:
    with tempfile.TemporaryDirectory() as d:
        can_emu, line = _emulator(["can", "--link", f"{d}/slcan"], "connect with")
        imu_emu, _ = _emulator(["serial", "--protocol", "bno08x-rvc", "--link", f"{d}/imu"], "try:")
        drivers = {"can": open_source(re.search(r"'(can://[^']+)'", line).group(1), io=io),
                   "imu": open_source(f"serial://{d}/imu?protocol=bno08x-rvc", io=io)}
        rings = {k: RingBuffer(1 << 15) for k in drivers}
        states = {k: set() for k in drivers}
        try:
            for k, drv in drivers.items():
                drv.start(rings[k])
            time.sleep(1.5)
            first = {k: r.written for k, r in rings.items()}
            old = sys.getswitchinterval()
            sys.setswitchinterval(busy_s)
            t0 = time.monotonic()
            for _ in range(frames):
                end = time.perf_counter() + busy_s
                while time.perf_counter() < end:
                    pass
                for k, drv in drivers.items():
                    rings[k].read_new_arrays()
                    states[k].add(drv.status().state)
            span = time.monotonic() - t0
            sys.setswitchinterval(old)
            st = {k: drv.status() for k, drv in drivers.items()}
        finally:
            for drv in drivers.values():
                drv.close()
            for p in (can_emu, imu_emu):
                p.send_signal(signal.SIGINT)
                p.communicate(timeout=20)
    for k in drivers:
        n = rings[k].written - first[k]
        d = st[k].detail
        lost = d.get("lost_events") if k == "imu" else d["recoveries"] + len(d["lost_nodes"])
        print(f"  io={io:7s} {k}: {n} samples in {span:.1f} s ({n / span:.0f}/s of 100/s), "
              f"{'heartbeat losses ' + str(lost) + ', ' if k == 'can' else ''}states {sorted(states[k])}, "
              f"{st[k].reconnects} reconnects, {st[k].device_drops} device drops, {st[k].ring_drops} ring drops")


def main() -> int:
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
    if "--starve" in sys.argv[1:]:
        print("300 ms frames holding the GIL, serial IMU and CAN rig streaming from other processes:")
        for io in ("thread", "process"):
            starved(io)
        return 0
    w = wit_stream(4000)
    b = bno_stream(20000)
    print("parser throughput (64-byte chunks, best of 3):")
    throughput("witmotion parser", wit.WitMotionParser, w, WIT_RATE)
    throughput("witmotion decoder (→ ToolSample)", WitMotionDecoder, w, WIT_RATE)
    throughput("bno08x-rvc parser", Bno08xRvcParser, b, BNO_RATE)
    throughput("bno08x-rvc decoder (→ ToolSample)", Bno08xRvcDecoder, b, BNO_RATE)
    junk = bytes(np.random.default_rng(0).integers(0, 256, 400_000, dtype=np.uint8))
    throughput("witmotion parser, random bytes", wit.WitMotionParser, junk, WIT_RATE)
    throughput("bno08x-rvc parser, random bytes", Bno08xRvcParser, junk, BNO_RATE)
    print("latency, bytes written to the pty → sample in the ring buffer:")
    latency("witmotion", rate=200.0)
    latency("bno08x-rvc", rate=100.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
