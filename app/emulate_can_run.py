"""`toolpuppet emulate can`: the CAN rig emulator run from the command line (until Ctrl-C, printing
its frame counts), and, with --session, a recorded, replayable CAN session (emulator → virtual bus
→ can:// driver → session Recorder) with the faults a lab bus shows.
"""

from __future__ import annotations

import math
import os
import time

from toolpuppet.app.emulate_can import CanRigEmulator


def run_can_emulator(rig: str = "drill_rail", motion: str = "drill", *, transport: str = "slcan",
                     channel: str = "toolpuppet-rig", link: str | None = None, bitrate: int | None = None,
                     mode: str | None = None, rate: float | None = None, heartbeat_ms: float | None = None,
                     speed: float = 1.0, seconds: float | None = None, record: str | None = None,
                     reply_delay_ms: tuple[float, float] | None = None, out=print) -> int:
    """`toolpuppet emulate can`: run a rig of CiA 406 encoders until Ctrl-C (or `seconds`).

    transport: slcan (a pty a separate process opens as can://slcan/<path>), socketcan (a real
    channel, e.g. can0), or virtual (python-can's in-process bus: only useful inside one process).
    record: a .log / .asc path that receives every frame on the bus (python-can Logger).
    Returns a process exit code (0 ok, 2 cannot start).
    """
    try:
        emu = CanRigEmulator(rig, motion, transport=transport, channel=channel, link=link, bitrate=bitrate,
                             mode=mode, rate=rate, heartbeat_ms=heartbeat_ms, speed=speed, record=record,
                             reply_delay_ms=reply_delay_ms)
        uri = emu.start()
    except Exception as e:  # a missing socketcan channel, a bad rig file, an unknown motion
        out(f"cannot start the CAN emulator: {type(e).__name__}: {e}")
        return 2
    out(f"emulating rig {emu.rig.name} ({', '.join(f'{j.name}=node {j.node}' for j in emu.rig.joints)}), "
        f"{emu.mode} mode, on {transport}")
    out(f"connect with: --source '{uri}'")
    try:
        end = math.inf if seconds is None else time.monotonic() + seconds
        last = time.monotonic()
        while time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))
            if time.monotonic() - last >= 5.0:
                last = time.monotonic()
                out(f"  sent {emu.frames_sent}, received {emu.frames_received}")
            if emu.failure:
                out(f"emulator stopped: {emu.failure}")
                return 1
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
        out(f"emulator closed: sent {emu.frames_sent['tpdo']} position frames ({emu.snapshots} snapshots), "
            f"{emu.frames_sent['heartbeat']} heartbeats; received {emu.frames_received['sync']} SYNC, "
            f"{emu.frames_received['nmt']} NMT")
    return 0


def record_can_session(directory: str, rig: str = "drill_rail", motion: str = "drill", *, seconds: float = 3.0,
                       mode: str | None = None, faults: bool = True, channel: str | None = None) -> dict:
    """Emulator → virtual bus → can:// driver with a session Recorder: a replayable CAN session.

    With `faults`, the middle of the take has what a lab bus shows: a frame with a wrong DLC, an
    unknown id, an EMCY and an encoder (the last joint) that stops and comes back (boot-up, NMT
    start). Returns the driver's final status detail.
    """
    from toolpuppet.drivers.ring import RingBuffer
    from toolpuppet.drivers.session import Recorder
    from toolpuppet.drivers.uri import open_source

    emu = CanRigEmulator(rig, motion, channel=channel or f"record-{os.getpid()}-{time.monotonic_ns()}", mode=mode)
    drv = open_source(emu.uri())
    rec = Recorder(directory, source_uri=drv.name, tool=getattr(emu.motion, "tool", None),
                   extra={"emulated": True, "rig": emu.rig.name, "motion": getattr(emu.motion, "name", "home")})
    drv.record_to(rec)
    ring = RingBuffer(1 << 15)
    try:
        drv.start(ring)
        emu.start()
        if faults:
            time.sleep(seconds * 0.3)
            emu.inject(0x180 + emu.rig.joints[0].node, b"\x01\x02")
            emu.inject(0x123, b"\x00\x01")
            emu.send_emcy(emu.rig.joints[1].node, 0x8110, 0x11)
            last = emu.rig.joints[-1].node
            emu.stop_node(last)
            time.sleep(0.4)
            emu.revive_node(last)
            time.sleep(max(0.0, seconds * 0.7 - 0.4))
        else:
            time.sleep(seconds)
        detail = drv.status().detail
    finally:
        drv.close()
        emu.close()
        rec.close()
    return detail
