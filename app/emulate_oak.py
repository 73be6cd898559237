"""`toolpuppet emulate oak`: the OAK-D emulator's frames (drivers/oak_emulator.py) through the
depthai host nodes and the pose chain, compared with the true poses; and the recording of an
emulated session (replay_logs/camera_rag).

    result = run_oak_emulator("rag_wipe", seconds=2)  # rendered → depthai host nodes → tool samples
    print(result.summary())                           # position / orientation error against the truth
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from toolpuppet.core.rotations import quat_to_matrix
from toolpuppet.drivers.oak_emulator import EmulatorConfig, OakEmulator, resolve_motion
from toolpuppet.drivers.oak_host import HostTagChain
from toolpuppet.drivers.oak_pose import PoseSettings, ToolPoseMapper


@dataclass
class EmulatorResult:
    samples: list
    truths: list
    position_error_m: np.ndarray       # per valid sample
    orientation_error_deg: np.ndarray
    corners_only_position_error_m: np.ndarray
    corners_only_orientation_error_deg: np.ndarray
    frames: int
    valid: int
    seconds_per_frame: float

    def summary(self) -> str:
        def s(a):
            return f"median {np.median(a):.4g}, p95 {np.percentile(a, 95):.4g}, max {np.max(a):.4g}" if len(a) else "—"
        return (f"{self.frames} frames, {self.valid} valid; position error (mm) refined: "
                f"{s(self.position_error_m * 1e3)}; corners only: {s(self.corners_only_position_error_m * 1e3)}; "
                f"orientation error (deg) refined: {s(self.orientation_error_deg)}; corners only: "
                f"{s(self.corners_only_orientation_error_deg)}; {self.seconds_per_frame * 1e3:.1f} ms/frame host chain")


def run_oak_emulator(motion: str = "rag_wipe", seconds: float = 2.0, *, fps: float = 30.0, seed: int = 0,
                     config: EmulatorConfig | None = None, settings: PoseSettings | None = None,
                     recorder=None, record_frames: bool = False, frames_s: float = math.inf,
                     on_sample=None) -> EmulatorResult:
    """Render `seconds` of `motion`, run the frames through the depthai host nodes and the pose
    chain, and compare with the truth. `recorder` (a drivers.session.Recorder) records the
    detections (and the frames of the first `frames_s` seconds with `record_frames`) as the live
    driver would."""
    from toolpuppet.core.pnp import rotation_angle

    cfg = config or EmulatorConfig(motion=motion, fps=fps, seed=seed)
    emu = OakEmulator(cfg)
    rig = cfg.rig()
    mapper = ToolPoseMapper(rig, settings)
    writer = None
    if recorder is not None:
        from toolpuppet.drivers.oak_session import OakSessionWriter
        writer = OakSessionWriter(recorder, f"oak://?emulate={cfg.motion}", rig=rig, intrinsics=emu.intr,
                                  record_frames=record_frames, family="tag36h11")
    samples, truths, pe, oe, pc, oc = [], [], [], [], [], []
    busy = 0.0
    n = 0
    with HostTagChain() as chain:
        for frame, truth in emu.frames(seconds):
            n += 1
            t0 = time.perf_counter()
            host_ns = int(frame.timestamp * 1e9)
            obs = chain.process(frame, host_ns)
            s = mapper.sample(obs, f"oak://?emulate={cfg.motion}")
            busy += time.perf_counter() - t0
            if writer is not None:
                writer.write(obs, frame if record_frames and truth.t < frames_s else None, s)
            samples.append(s)
            truths.append(truth)
            if on_sample is not None:
                on_sample(s)
            if s.valid:
                R = quat_to_matrix(s.orientation)
                pe.append(np.linalg.norm(s.position - truth.tool_position))
                oe.append(np.degrees(rotation_angle(R, truth.tool_R)))
                tp = mapper.last
                Rc, pcx = rig.tool_pose(tp.corners_only.R, tp.corners_only.t)
                pc.append(np.linalg.norm(pcx - truth.tool_position))
                oc.append(np.degrees(rotation_angle(Rc, truth.tool_R)))
    if writer is not None:
        writer.close()
    return EmulatorResult(samples, truths, np.array(pe), np.array(oe), np.array(pc), np.array(oc), n,
                          sum(s.valid for s in samples), busy / max(n, 1))



def record_emulated_session(directory, motion: str = "rag_wipe", seconds: float = 10.5, *, fps: float = 30.0,
                            seed: int = 0, record_frames: bool = True, frames_s: float = 0.2) -> EmulatorResult:
    """Record an emulated OAK session (as `toolpuppet live --record --record-frames` would) into
    `directory`, the frames of the first `frames_s` seconds only (they are ~0.5 MB each);
    replay_logs/camera_rag was made with the defaults."""
    from toolpuppet.drivers.session import Recorder
    cfg = EmulatorConfig(motion=motion, fps=fps, seed=seed)
    rec = Recorder(directory, source_uri=f"oak://?emulate={motion}", tool=resolve_motion(motion).tool,
                   extra={"emulator": {"motion": motion, "fps": fps, "seed": seed, "seconds": seconds,
                                       "frames_s": frames_s if math.isfinite(frames_s) else None}})
    try:
        return run_oak_emulator(motion, seconds, config=cfg, recorder=rec, record_frames=record_frames,
                                frames_s=frames_s)
    finally:
        rec.close()

if __name__ == "__main__":   # python -m toolpuppet.app.emulate_oak
    print(run_oak_emulator("rag_wipe", 3.0).summary())
