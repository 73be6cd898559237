"""CAN encoder rig emulator: CiA 406 encoders of a rig, driven by a core tool motion.

    emu = CanRigEmulator("drill_rail", "drill", transport="virtual", channel="rig0")
    uri = emu.start()            # can://virtual/rig0?rig=drill_rail  (what the driver opens)
    ...  emu.stop_node(3); emu.revive_node(3); emu.send_emcy(2, 0x5000); emu.error_frame(bus_off=True)
    emu.close()

Faults a lab bus shows, for the tests and bench/bench_can.py: `reply_delay_ms=(median, max)`
(replies leave a random, heavy-tailed delay after the SYNC or timer that latched them, in bus
order, as an adapter's or a host's latency delays them), `send_emcy` / `emcy_reset` (EMCY then its
0000h reset), `preop_node` (back in pre-operational without a boot-up frame), `garbage(b"\xff")`
(bytes on the SLCAN line), `stop_node` (a node falls silent: no heartbeat, no PDO).

    CanRigEmulator("drill_rail", "drill", transport="slcan", link="/tmp/ttySLCAN").start()
        → can://slcan//tmp/ttySLCAN?...   (a pseudo-terminal speaking the SLCAN/Lawicel ASCII protocol,
          so another process can attach with no CAN hardware; unplug()/replug() make it vanish)
    CanRigEmulator(..., transport="socketcan", channel="can0")  (a real SocketCAN channel)

The transports live in app/emulate_can_ports.py; `run_can_emulator(...)`, the blocking form for
`toolpuppet emulate can`, and `record_can_session(...)` in app/emulate_can_run.py.

Each node behaves as a CiA 301/406 encoder: boot-up heartbeat (0x700+n, 0x00), then
pre-operational; NMT start/stop/pre-operational/reset (0x000) change its state; heartbeats every
`heartbeat_ms` with the state; position TPDOs (0x180+n, 6004h u32 LE) only while operational —
in sync mode one per SYNC (0x080) received, in event mode at `rate` Hz on its own timer.

The joint values come from the motion's tool poses through the rig's inverse kinematics
(core.rig.rig_ik, warm-started along the trajectory, tabulated over one period and interpolated),
then become counts by the rig file's resolution, direction and zero (core.rig.joints_to_counts).
`history` keeps, per position snapshot sent, (index, SYNC counter or None, emulator time, joint
values, counts, latch time as monotonic ns), so a test can compare the driver's pose with the
rig's forward kinematics of the emulated joint values (`conformance`: position error against the
true pose at each sample's time, timing error against the latch).

Frames are packed here with struct (not with drivers.canopen), so tests that decode the
emulator's output cross-check the two.
"""

from __future__ import annotations

import math
import struct
import sys
import threading
import time
from collections import deque

import numpy as np

from toolpuppet.app.emulate_can_ports import BusPort, SlcanPort
from toolpuppet.core.motions import motion
from toolpuppet.core.rig import Rig, counts_to_joints, joints_to_counts, rig_fk, rig_ik

TRANSPORTS = ("virtual", "slcan", "socketcan")
BOOTUP, STOPPED, OPERATIONAL, PREOP = 0x00, 0x04, 0x05, 0x7F
CATCH_UP_TICKS = 8


def find_motion(name: str):
    """A core motion by name (`drill_push`), by its tool (`drill`), or `home` (the rig holds its home pose)."""
    if name == "home":
        return name
    try:
        return motion(name)
    except KeyError as e:
        raise ValueError(f"{e.args[0]}, or home") from None


def joint_trajectory(rig: Rig, motion, rate: float = 100.0, chunk: int = 25) -> tuple[np.ndarray, np.ndarray, float]:
    """(times (K,), joint values (K, n), period) over one period of `motion` via the rig's IK.

    The first frame is solved from the rig's IK seed; then chunks of frames are solved together,
    each warm-started from the previous chunk's last solution, so the arm keeps one branch.
    """
    if motion == "home":
        return np.array([0.0, 1.0]), np.stack([rig.home, rig.home]), 1.0
    period = float(motion.period)
    t = np.arange(0.0, period, 1.0 / rate)
    pos, quat = motion(t)
    q_prev, _ = rig_ik(rig, pos[:1], quat[:1], iters=300)
    q_prev = q_prev[0]
    out = np.empty((len(t), rig.n))
    for k in range(0, len(t), chunk):
        qk, _ = rig_ik(rig, pos[k:k + chunk], quat[k:k + chunk], q_prev, iters=80)
        out[k:k + chunk] = qk
        q_prev = qk[-1]
    return t, out, period


# --- the rig of encoders ------------------------------------------------------------------------------
class _Node:
    def __init__(self, node: int) -> None:
        self.node = node
        self.state = BOOTUP
        self.powered = True
        self.next_hb = 0.0


class CanRigEmulator:
    """A rig of CiA 406 encoders on a CAN transport, driven by a tool motion (module docstring)."""

    def __init__(self, rig: str | Rig = "drill_rail", motion: str = "drill", *, transport: str = "virtual",
                 channel: str = "toolpuppet-rig", link: str | None = None, bitrate: int | None = None,
                 mode: str | None = None, rate: float | None = None, heartbeat_ms: float | None = None,
                 speed: float = 1.0, ik_rate: float = 100.0, start_operational: bool = False,
                 record: str | None = None, history: int = 20000,
                 reply_delay_ms: tuple[float, float] | None = None, seed: int = 0) -> None:
        from toolpuppet.drivers.rigs import load_rig
        if isinstance(rig, Rig):
            self.rig, self.rig_arg = rig, rig.name
        else:
            self.rig, _, _ = load_rig(rig)
            self.rig_arg = str(rig)
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {', '.join(TRANSPORTS)}, not {transport!r}")
        self.motion = find_motion(motion)
        self.transport, self.channel, self.link = transport, channel, link
        self.bitrate = bitrate or self.rig.bus.bitrate
        self.mode = mode or self.rig.bus.mode
        if self.mode not in ("sync", "event"):
            raise ValueError("mode must be sync or event")
        self.rate = float(rate or self.rig.bus.pdo_hz)
        self.heartbeat_s = (heartbeat_ms or self.rig.bus.heartbeat_ms) * 1e-3
        self.speed = speed
        self.pdo_base = {1: 0x180, 2: 0x280, 3: 0x380, 4: 0x480}[self.rig.bus.pdo]
        self.t_table, self.q_table, self.period = joint_trajectory(self.rig, self.motion, ik_rate)
        self.nodes = {j.node: _Node(j.node) for j in self.rig.joints}
        self.start_operational = start_operational
        self.history: deque = deque(maxlen=history)
        self.frames_sent = {"tpdo": 0, "heartbeat": 0, "emcy": 0, "raw": 0, "error": 0}
        self.frames_received = {"sync": 0, "nmt": 0, "other": 0}
        self.snapshots = 0
        self.record = record
        self._rec = None
        self._port = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._t0 = 0.0
        self._inject: deque = deque()
        if reply_delay_ms is not None and not 0 < reply_delay_ms[0] <= reply_delay_ms[1]:
            raise ValueError("reply_delay_ms must be (median, max) with 0 < median <= max")
        self.reply_delay_ms = reply_delay_ms
        self._rng = np.random.default_rng(seed)
        self._due: deque = deque()          # delayed replies: (monotonic due, cob, data)
        self.reply_delays: deque = deque(maxlen=history)   # seconds from latch to send, per reply burst

    # --- motion → counts ------------------------------------------------------------------------
    def joints_at(self, t: float) -> np.ndarray:
        """Emulated joint values at motion time t (linear in the IK table, periodic)."""
        u = math.fmod(t, self.period)
        tt = self.t_table
        k = int(np.searchsorted(tt, u, side="right") - 1)
        k = max(0, min(k, len(tt) - 1))
        k1 = (k + 1) % len(tt)
        t1 = tt[k1] if k1 else self.period
        w = 0.0 if t1 <= tt[k] else (u - tt[k]) / (t1 - tt[k])
        return self.q_table[k] * (1.0 - w) + self.q_table[k1] * w

    def motion_time(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    # --- life cycle -----------------------------------------------------------------------------
    def uri(self) -> str:
        """The can:// URI a driver opens to read this rig."""
        q = f"rig={self.rig_arg}&mode={self.mode}&heartbeat_ms={self.heartbeat_s * 1e3:g}"
        if self.transport == "virtual":
            return f"can://virtual/{self.channel}?{q}"
        if self.transport == "slcan":
            return f"can://slcan/{self._port.path}?bitrate={self.bitrate}&{q}"
        return f"can://socketcan/{self.channel}?bitrate={self.bitrate}&{q}"

    def start(self) -> str:
        if self.transport == "slcan":
            self._port = SlcanPort(self.link)
        else:
            self._port = BusPort(self.transport, self.channel, self.bitrate)
        if self.record:
            import can
            self._rec = can.Logger(self.record)
        self._t0 = time.monotonic()
        now = 0.0
        for n in self.nodes.values():
            n.state = OPERATIONAL if self.start_operational else BOOTUP
            n.next_hb = now
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="toolpuppet-emulate-can", daemon=True)
        self._thread.start()
        return self.uri()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._port is not None:
            self._port.close()
            self._port = None
        if self._rec is not None:
            self._rec.stop()
            self._rec = None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def truth_at(self, host_ns) -> tuple[np.ndarray, np.ndarray]:
        """The rig's true tool pose (positions (N,3), quaternions (N,4)) at host monotonic times
        (ns): the forward kinematics of the emulated joint values then (the same clock in every
        process of this machine)."""
        t = (np.atleast_1d(np.asarray(host_ns, dtype=np.int64)) * 1e-9 - self._t0) * self.speed
        return rig_fk(self.rig, np.stack([self.joints_at(float(u)) for u in t]))

    def conformance(self, samples) -> dict:
        """How well `samples` (valid ToolSamples from a driver reading this rig) match the truth:
        position error against the true pose at each sample's host time (m), and timing error, the
        sample's host time minus when the encoders latched its positions (s; matched by the pose
        the counts give), over the samples matched to a latch."""
        samples = [s for s in samples if s.valid]
        if not samples:
            return {"n": 0, "position_err": np.zeros(0), "timing_err": np.zeros(0), "unmatched": 0}
        hist = list(self.history)
        pos_h, _ = rig_fk(self.rig, counts_to_joints(self.rig, np.array([h[4] for h in hist])))
        latches: dict = {}             # pose → latch times (a still rig repeats its counts)
        for p, h in zip(pos_h, hist):
            latches.setdefault(tuple(np.round(p * 1e7).astype(np.int64)), []).append(h[5])
        host = np.array([s.host_time_ns for s in samples], np.int64)
        pos = np.array([s.position for s in samples])
        true_p, _ = self.truth_at(host)
        timing = []
        for h, p in zip(host, pos):
            cands = latches.get(tuple(np.round(p * 1e7).astype(np.int64)))
            if cands:
                timing.append((h - min(cands, key=lambda t: abs(h - t))) * 1e-9)   # the nearest such latch
        timing = np.array(timing)
        return {"n": len(samples), "position_err": np.linalg.norm(pos - true_p, axis=1), "timing_err": timing,
                "unmatched": len(samples) - len(timing)}

    # --- faults ---------------------------------------------------------------------------------
    def stop_node(self, node: int) -> None:
        """The encoder loses power: no heartbeat, no PDO (the driver must notice)."""
        with self._lock:
            self.nodes[node].powered = False

    def revive_node(self, node: int) -> None:
        """Power returns: boot-up heartbeat, then pre-operational until an NMT start."""
        with self._lock:
            n = self.nodes[node]
            n.powered, n.state, n.next_hb = True, BOOTUP, 0.0

    def send_emcy(self, node: int, code: int = 0x5000, register: int = 0x01, data: bytes = b"") -> None:
        self.inject(0x080 + node, struct.pack("<HB5s", code, register, data.ljust(5, b"\0")))

    def emcy_reset(self, node: int) -> None:
        """The node's EMCY error is over: EMCY with code 0000h (error reset / no error)."""
        self.send_emcy(node, 0x0000, 0x00)

    def preop_node(self, node: int) -> None:
        """The node drops back to pre-operational without a boot-up frame (its heartbeat says 7Fh);
        it sends no PDO until an NMT start."""
        with self._lock:
            self.nodes[node].state = PREOP

    def garbage(self, data: bytes = b"\xff") -> None:
        """Raw bytes on the SLCAN line (noise, a half-written frame such as b't1X2\\r')."""
        if not isinstance(self._port, SlcanPort):
            raise RuntimeError("garbage() needs the slcan transport")
        self._port._write(bytes(data))

    def inject(self, cob: int, data: bytes, *, extended: bool = False) -> None:
        """Put a raw frame on the bus (wrong DLC, unknown ids …) from the emulator thread."""
        self._inject.append((cob, bytes(data), extended, False))

    def error_frame(self, bus_off: bool = False) -> None:
        """An error frame (SocketCAN style: class bits in the id; 0x40 = bus-off). Not on SLCAN."""
        self._inject.append((0x40 if bus_off else 0x80, bytes(8), True, True))

    def unplug(self) -> None:
        """SLCAN: the adapter vanishes (the pty closes); the encoders keep running on their bus."""
        if not isinstance(self._port, SlcanPort):
            raise RuntimeError("unplug() needs the slcan transport")
        self._port.unplug()

    def replug(self) -> str:
        self._port.plug()
        return self._port.path

    @property
    def path(self) -> str | None:
        return self._port.path if isinstance(self._port, SlcanPort) else None

    # --- the loop -------------------------------------------------------------------------------
    def _send(self, cob: int, data: bytes, kind: str, *, extended=False, error=False, timestamp=None) -> bool:
        ts = time.time() if timestamp is None else timestamp
        ok = self._port.send(cob, data, extended=extended, error=error, timestamp=ts)
        if ok:
            self.frames_sent[kind] += 1
            if self._rec is not None:
                import can
                self._rec.on_message_received(can.Message(timestamp=ts, arbitration_id=cob, data=data,
                                                          is_extended_id=extended or error, is_error_frame=error,
                                                          channel=self.channel))
        return ok

    def _reply_delay(self) -> float:
        """Seconds from latch to send: log-normal around the median, its 3σ at the max, clipped."""
        med, top = self.reply_delay_ms
        sigma = math.log(top / med) / 3.0 if top > med else 0.0
        return min(top, med * math.exp(sigma * float(self._rng.standard_normal()))) * 1e-3

    def _flush_due(self) -> None:
        now = time.monotonic()
        while self._due and self._due[0][0] <= now:
            _, cob, data = self._due.popleft()
            self._send(cob, data, "tpdo")

    def _snapshot(self, counter: int | None, at: float | None = None) -> None:
        """The encoders latch their positions now, or at monotonic time `at` (an event timer's tick
        this thread reached late), and send them (after the reply delay, if any)."""
        stamp = time.time()
        latch_ns = time.monotonic_ns() if at is None else int(at * 1e9)
        t = self.motion_time() if at is None else (at - self._t0) * self.speed
        q = self.joints_at(t)
        counts = joints_to_counts(self.rig, q)
        sent = []
        with self._lock:
            live = [(i, j.node) for i, j in enumerate(self.rig.joints)
                    if self.nodes[j.node].powered and self.nodes[j.node].state == OPERATIONAL]
        if not live:
            return
        self.history.append((self.snapshots, counter, t, q, counts, latch_ns))
        self.snapshots += 1
        if self.reply_delay_ms is not None:
            # in bus order after what is still queued; a classic frame takes ~0.25 ms at 500 kbit/s
            d = self._reply_delay()
            self.reply_delays.append(d)
            due = max(latch_ns * 1e-9 + d, self._due[-1][0] if self._due else 0.0)
            for k, (i, node) in enumerate(live):
                self._due.append((due + 2.5e-4 * k, self.pdo_base + node, struct.pack("<I", int(counts[i]))))
            self._flush_due()
            return
        for i, node in live:
            if self._send(self.pdo_base + node, struct.pack("<I", int(counts[i])), "tpdo", timestamp=stamp):
                sent.append(node)

    def _nmt(self, data: bytes) -> None:
        if len(data) != 2:
            return
        cmd, target = data[0], data[1]
        with self._lock:
            for n in self.nodes.values():
                if target not in (0, n.node) or not n.powered:
                    continue
                if cmd == 0x01:
                    n.state = OPERATIONAL
                elif cmd == 0x02:
                    n.state = STOPPED
                elif cmd == 0x80:
                    n.state = PREOP
                elif cmd in (0x81, 0x82):
                    n.state, n.next_hb = BOOTUP, 0.0

    def _heartbeats(self, now: float) -> None:
        with self._lock:
            due = [n for n in self.nodes.values() if n.powered and now >= n.next_hb]
            for n in due:
                state = n.state
                if n.state == BOOTUP:
                    n.state = PREOP
                n.next_hb = now + self.heartbeat_s if state != BOOTUP else now + 0.002
                n._hb = state
        for n in due:
            self._send(0x700 + n.node, bytes((n._hb,)), "heartbeat")

    def _loop(self) -> None:
        period = 1.0 / self.rate
        next_pdo = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic() - self._t0
                while self._inject:
                    cob, data, ext, err = self._inject.popleft()
                    self._send(cob, data, "error" if err else ("emcy" if 0x81 <= cob <= 0xFF else "raw"),
                               extended=ext, error=err)
                self._heartbeats(now)
                self._flush_due()
                if self.mode == "event":
                    # an encoder's timer: it latched on its grid, and what this thread was late for
                    # goes out late, a few ticks per pass so heartbeats keep their period
                    for _ in range(CATCH_UP_TICKS):
                        if now < next_pdo:
                            break
                        self._snapshot(None, at=self._t0 + next_pdo)
                        next_pdo += period
                wake = min([n.next_hb for n in self.nodes.values() if n.powered] + [now + 0.01]
                           + ([next_pdo] if self.mode == "event" else [])
                           + ([self._due[0][0] - self._t0] if self._due else []))
                frame = self._port.recv(max(0.0, wake - (time.monotonic() - self._t0)))
                if frame is None:
                    continue
                cob, data = frame
                if self._rec is not None:
                    import can
                    self._rec.on_message_received(can.Message(timestamp=time.time(), arbitration_id=cob, data=data,
                                                              is_extended_id=False, is_rx=False,
                                                              channel=self.channel))
                if cob == 0x080:
                    self.frames_received["sync"] += 1
                    if self.mode == "sync":       # the encoders latch as the SYNC reaches them
                        self._snapshot(data[0] if len(data) == 1 else None, at=self._port.last_arrival)
                elif cob == 0x000:
                    self.frames_received["nmt"] += 1
                    self._nmt(data)
                else:
                    self.frames_received["other"] += 1
        except Exception as e:  # keep the emulator's failure visible to the test or the console
            self.failure = f"{type(e).__name__}: {e}"
            raise

    failure = ""


if __name__ == "__main__":  # python -m toolpuppet.app.emulate_can --rig drill_rail --motion drill --link /tmp/tty
    from toolpuppet.app.cli import main

    sys.exit(main(["emulate", "can", *sys.argv[1:]]))
