"""Host-side cost of the OAK chain per 640x400 frame: detection (depthai AprilTag on the host),
spatial (depthai SpatialLocationCalculator on the host, 9 ROIs), pose (IPPE + LM with depth), and the
frame rate it sustains on this machine. Also the emulator's render time. Prints; asserts nothing.

    .venv/bin/python bench/bench_oak.py [frames]
"""

import sys
import time

import numpy as np

from toolpuppet.drivers.oak_emulator import EmulatorConfig, OakEmulator
from toolpuppet.drivers.oak_host import FrameObservation, HostTagChain
from toolpuppet.drivers.oak_pose import estimate_tag_pose


def main(n: int = 90) -> None:
    emu = OakEmulator(EmulatorConfig())
    t0 = time.perf_counter()
    frames = [emu.render(k, k / 30.0, k / 30.0)[0] for k in range(n)]
    render = (time.perf_counter() - t0) / n
    for decimate in (2, 1):
        det, spa, pose = [], [], []
        with HostTagChain(decimate=decimate) as chain:
            chain.process(frames[0])        # warm-up
            for f in frames:
                a = time.perf_counter()
                tags = chain.detect(f)
                b = time.perf_counter()
                sp = chain.spatial(f, tags)
                c = time.perf_counter()
                estimate_tag_pose(FrameObservation(f.seq, f.timestamp, f.device_time, f.intrinsics, tags, sp), 3, 0.12)
                d = time.perf_counter()
                det.append(b - a), spa.append(c - b), pose.append(d - c)
        tot = np.array(det) + np.array(spa) + np.array(pose)

        def ms(x):
            x = np.asarray(x) * 1e3
            return f"median {np.median(x):6.2f} ms  p95 {np.percentile(x, 95):6.2f} ms"
        print(f"640x400, quadDecimate={decimate}, {n} frames, one tag (~36 px) at ~1.5 m")
        print(f"  detection (AprilTag, host) {ms(det)}")
        print(f"  spatial (SLC, host, 9 ROI) {ms(spa)}")
        print(f"  pose (IPPE + LM + depth)   {ms(pose)}")
        print(f"  total                      {ms(tot)}  -> sustains {1.0 / np.median(tot):.0f} frames/s")
    print(f"emulator render (mono + depth) {render * 1e3:.1f} ms/frame")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 90)
