"""CAN encoder driver: decode throughput and frame → ring-buffer latency (prints; not a test).

    .venv/bin/python bench/bench_can.py              # 4 encoders × 1 kHz for 60 s, plus decode throughput
    .venv/bin/python bench/bench_can.py --seconds 10 --rig measuring_arm6 --rate 500

1. Decode throughput: CanDecoder alone on pre-built frames (TPDOs + heartbeats), frames/s and µs per
   pose, for sync and event grouping.
2. Live: the emulator (event mode: every encoder sends its TPDO at --rate Hz, stamped when it
   latches the position) → python-can virtual bus → can:// driver thread → ring buffer. Counts every
   frame sent and every frame the driver decoded (none may be lost), every pose pushed, and the
   latency from the completing frame's timestamp to the moment the ring holds the pose (time.time()
   at push − frame timestamp): p50 / p99 / max.
"""

from __future__ import annotations

import argparse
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", default="drill_rail")
    ap.add_argument("--rate", type=float, default=1000.0, help="TPDOs per second per encoder")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--skip-decode", action="store_true")
    ap.add_argument("--switch-interval-ms", type=float, default=None,
                    help="sys.setswitchinterval for the run (CPython default 5 ms): the emulator, the driver and "
                         "the consumer share one interpreter here, so a thread may wait that long for the GIL")
    a = ap.parse_args(argv)
    if a.switch_interval_ms is not None:
        sys.setswitchinterval(a.switch_interval_ms * 1e-3)
    print(f"python {sys.version.split()[0]}, GIL switch interval {sys.getswitchinterval() * 1e3:g} ms")
    if not a.skip_decode:
        decode_throughput(a.rig)
    return live(a.rig, a.rate, a.seconds)


if __name__ == "__main__":
    sys.exit(main())
