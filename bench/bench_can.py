"""CAN encoder driver: decode throughput and frame → ring-buffer latency (prints; not a test).

    .venv/bin/python bench/bench_can.py              # 4 encoders × 1 kHz for 60 s, plus decode throughput
    .venv/bin/python bench/bench_can.py --seconds 10 --rig measuring_arm6 --rate 500
    .venv/bin/python bench/bench_can.py --conformance   # the CAN link against every injected fault

1. Decode throughput: CanDecoder alone on pre-built frames (TPDOs + heartbeats), frames/s and µs per
   pose, for sync and event grouping.
2. Live: the emulator (event mode: every encoder sends its TPDO at --rate Hz, stamped when it
   latches the position) → python-can virtual bus → can:// driver thread → ring buffer. Counts every
   frame sent and every frame the driver decoded (none may be lost), every pose pushed, and the
   latency from the completing frame's timestamp to the moment the ring holds the pose (time.time()
   at push − frame timestamp): p50 / p99 / max.
3. Conformance (`--conformance`): the emulator on an SLCAN pty with the faults of issue #14, the
   driver as `live` runs it (its I/O in its own process). Timing: replies 1.2 ms (median) to 34 ms
   after their SYNC or timer tick; per mode, the replies' delay (what receive-time stamps would
   carry), the samples' timing error against the encoders' latch and their position error against
   the true pose at the sample's time: p50 / p95 / max. Faults: garbage bytes on the line, an EMCY
   and its reset, a node back in pre-operational without boot-up, a node silent for 1 s, the
   adapter unplugged for 1 s: how long until the status shows it and until valid poses again,
   and whether the link had to reconnect.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import can
import numpy as np

from toolpuppet.app.emulate_can import CanRigEmulator
from toolpuppet.core.rig import joints_to_counts
from toolpuppet.drivers import RingBuffer, open_source
from toolpuppet.drivers.can_decoder import CanDecoder
from toolpuppet.drivers.rigs import load_rig


def decode_throughput(rig_name: str, n_vectors: int = 20000) -> None:
    rig, _, _ = load_rig(rig_name)
    for mode in ("sync", "event"):
        msgs, t = [], 1000.0
        for n in rig.nodes:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x700 + n, is_extended_id=False, data=b"\x05"))
        for k in range(n_vectors):
            q = rig.home + 0.01 * np.sin(k / 200.0 + np.arange(rig.n))
            c = joints_to_counts(rig, q)
            if mode == "sync":
                msgs.append(can.Message(timestamp=t, arbitration_id=0x080, is_extended_id=False, data=b""))
            for i, n in enumerate(rig.nodes):
                msgs.append(can.Message(timestamp=t + 1e-5 * (i + 1), arbitration_id=0x180 + n, is_extended_id=False,
                                        data=int(c[i]).to_bytes(4, "little")))
            if k % 100 == 0:
                for n in rig.nodes:
                    msgs.append(can.Message(timestamp=t, arbitration_id=0x700 + n, is_extended_id=False, data=b"\x05"))
            t += 0.001
        dec = CanDecoder(rig, mode=mode, window_ms=0.5)
        t0 = time.perf_counter()
        poses = 0
        for m in msgs:
            poses += len(dec.feed(m, 0))
        dt = time.perf_counter() - t0
        print(f"decode {rig.name} {mode:5s}: {len(msgs)} frames → {poses} poses in {dt:.2f} s: "
              f"{len(msgs) / dt:,.0f} frames/s, {dt / poses * 1e6:.1f} µs per pose (frames + FK)")


def live(rig_name: str, rate: float, seconds: float) -> int:
    emu = CanRigEmulator(rig_name, "drill", channel=f"bench-{time.monotonic_ns()}", mode="event", rate=rate,
                         start_operational=True)
    drv = open_source(emu.uri() + "&window_ms=0.5")
    ring = RingBuffer(1 << 16)
    lat = []
    drv.on_sample = lambda s: lat.append(time.time() - s.device_time)
    drv.start(ring)
    emu.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        time.sleep(min(0.05, seconds - (time.monotonic() - t0)))
        ring.read_new_arrays()                  # a consumer, as the render loop is
    emu.close()
    end = time.monotonic() + 5
    while drv.status().detail["tpdo"] < emu.frames_sent["tpdo"] and time.monotonic() < end:
        time.sleep(0.01)
    ring.read_new_arrays()
    st = drv.status()
    drv.close()
    d = st.detail
    lat_ms = np.array(lat) * 1e3
    lost = emu.frames_sent["tpdo"] - d["tpdo"]
    print(f"live {emu.rig.name}: {emu.rig.n} encoders × {rate:g} Hz for {seconds:g} s on the virtual bus")
    print(f"  TPDO frames sent {emu.frames_sent['tpdo']}, decoded by the driver {d['tpdo']} (lost {lost}); "
          f"vectors sent {emu.snapshots}, poses pushed {st.samples} (valid {d['groups']}), ring drops {ring.dropped}, "
          f"incomplete/replaced/out-of-window {d['incomplete']}/{d['replaced']}/{d['out_of_window']}")
    print(f"  frame timestamp → ring latency: p50 {np.percentile(lat_ms, 50):.3f} ms, "
          f"p99 {np.percentile(lat_ms, 99):.3f} ms, max {lat_ms.max():.3f} ms (target p99 ≤ 2 ms)")
    return 0 if lost == 0 and d["groups"] == emu.snapshots else 1


def _pct(a, scale=1e3) -> str:
    a = np.asarray(a, float) * scale
    return f"p50 {np.percentile(a, 50):.3f}, p95 {np.percentile(a, 95):.3f}, max {a.max():.3f}" if a.size else "none"


def _timing(mode: str, seconds: float, link: str) -> None:
    emu = CanRigEmulator("drill_rail", "drill", transport="slcan", link=link, mode=mode, reply_delay_ms=(1.2, 34.0))
    drv = open_source(emu.start(), io="process")
    ring = RingBuffer(1 << 15)
    try:
        drv.start(ring)
        time.sleep(seconds)
        samples = ring.read_new()
        st = drv.status()
    finally:
        drv.close()
        emu.close()
    c = emu.conformance(samples)
    d = st.detail
    print(f"  {mode:5s}: {c['n']} poses ({st.device_drops} drops: {d['incomplete']} incomplete, {d['stale_runs']} stale "
          f"runs, {d['before_sync']} replies with no SYNC; {c['unmatched']} not matched to a latch); "
          f"reply delay after latch [ms] {_pct(emu.reply_delays)}")
    print(f"         timing error [ms] {_pct(np.abs(c['timing_err']))}; position error [mm] {_pct(c['position_err'])}")


class _Watch:
    """A rig on an SLCAN pty and the driver; times from a fault to what the status and ring show."""

    def __init__(self, link: str) -> None:
        self.emu = CanRigEmulator("drill_rail", "drill", transport="slcan", link=link)
        self.drv = open_source(self.emu.start() + "&retry_max=0.2", io="process")
        self.ring = RingBuffer(1 << 15)
        self.valid_ns: list[int] = []            # host times of every valid sample read so far
        self.drv.start(self.ring)
        self.wait(lambda: self.valid_ns, 10.0)

    def _pump(self) -> None:
        a = self.ring.read_new_arrays()
        self.valid_ns += a["host_time_ns"][a["valid"]].tolist()

    def wait(self, cond, timeout: float = 10.0) -> float:
        """Seconds until cond() holds (polling every 5 ms, reading the ring), nan on timeout."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            self._pump()
            if cond():
                return time.monotonic() - t0
            time.sleep(0.005)
        return math.nan

    def back(self, t_ns: int) -> float:
        """Seconds from t_ns to the first valid pose after it (nan: none within 10 s)."""
        def first():
            k = np.searchsorted(self.valid_ns, t_ns, side="right")
            return self.valid_ns[k] if k < len(self.valid_ns) else None
        self.wait(lambda: first() is not None)
        got = first()
        return math.nan if got is None else (got - t_ns) * 1e-9

    def close(self):
        st = self.drv.status()
        self.drv.close()
        self.emu.close()
        return st


def _faults(link: str) -> None:
    w = _Watch(link)
    emu, drv = w.emu, w.drv
    try:
        rec0 = drv.status().reconnects
        t = time.monotonic_ns()
        for junk in (b"\xff", b"t1X2\r", b"\xfe\xfe\xfe"):
            emu.garbage(junk)
        shown = w.wait(lambda: drv.status().detail.get("line_faults", 0) >= 1)
        gap = w.back(t)
        w.wait(lambda: False, 0.3)
        print(f"  garbage 0xFF, t1X2, FE FE FE: in the status after {shown * 1e3:.0f} ms "
              f"({drv.status().detail['line_faults']} noisy lines), next valid pose {gap * 1e3:.1f} ms after, "
              f"reconnects {drv.status().reconnects - rec0}")
        emu.send_emcy(2, 0x7300, 0x01)
        shown = w.wait(lambda: bool(drv.status().detail.get("active_emcy")))
        line = drv.status().last_error
        emu.emcy_reset(2)
        reset = w.wait(lambda: not drv.status().detail.get("active_emcy"))
        print(f"  EMCY 7300h reg 01h: in the status after {shown * 1e3:.0f} ms ({line!r}); its reset after "
              f"{reset * 1e3:.0f} ms; errors {drv.status().errors}")
        nmt = drv.status().detail["nmt_sent"]
        t = time.monotonic_ns()
        emu.preop_node(3)
        started = w.wait(lambda: drv.status().detail["nmt_sent"] > nmt)
        back = w.back(t)
        print(f"  node 3 pre-operational without boot-up: NMT start after {started * 1e3:.0f} ms, valid poses "
              f"{back * 1e3:.0f} ms after the fault")
        emu.stop_node(4)
        lost = w.wait(lambda: drv.status().detail["lost_nodes"] == [4])
        time.sleep(1.0)
        t = time.monotonic_ns()
        emu.revive_node(4)
        back = w.back(t)
        print(f"  node 4 silent 1 s: lost after {lost * 1e3:.0f} ms (heartbeat 100 ms × 2.5), valid poses "
              f"{back * 1e3:.0f} ms after it came back (boot-up → NMT start)")
        rec0 = drv.status().reconnects
        emu.unplug()
        gone = w.wait(lambda: drv.status().state == "disconnected")
        time.sleep(1.0)
        t = time.monotonic_ns()
        emu.replug()
        back = w.back(t)
        n0 = drv.status().samples
        w.wait(lambda: drv.status().samples >= n0 + 20)
        print(f"  adapter unplugged 1 s: disconnected after {gone * 1e3:.0f} ms, valid poses {back * 1e3:.0f} ms after "
              f"replug ({drv.status().reconnects - rec0} reconnect), rate then {drv.status().sample_rate_hz:.0f} Hz")
    finally:
        st = w.close()
    print(f"  end: {st.line()[len(st.source) + 2:]}")


def conformance(seconds: float) -> None:
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        print(f"CAN conformance, drill_rail on an SLCAN pty, driver I/O in its own process ({seconds:g} s per mode):")
        for mode in ("sync", "event"):
            _timing(mode, seconds, f"{d}/slcan-{mode}")
        print("fault recovery (sync mode):")
        _faults(f"{d}/slcan-faults")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", default="drill_rail")
    ap.add_argument("--rate", type=float, default=1000.0, help="TPDOs per second per encoder")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--skip-decode", action="store_true")
    ap.add_argument("--conformance", action="store_true", help="only the conformance run (timing, faults)")
    ap.add_argument("--switch-interval-ms", type=float, default=None,
                    help="sys.setswitchinterval for the run (CPython default 5 ms): the emulator, the driver and "
                         "the consumer share one interpreter here, so a thread may wait that long for the GIL")
    a = ap.parse_args(argv)
    if a.switch_interval_ms is not None:
        sys.setswitchinterval(a.switch_interval_ms * 1e-3)
    print(f"python {sys.version.split()[0]}, GIL switch interval {sys.getswitchinterval() * 1e3:g} ms")
    if a.conformance:
        conformance(min(a.seconds, 10.0))
        return 0
    if not a.skip_decode:
        decode_throughput(a.rig)
    return live(a.rig, a.rate, a.seconds)


if __name__ == "__main__":
    sys.exit(main())
