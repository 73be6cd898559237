"""CanDecoder: CANopen frames of an encoder rig → ToolSamples; pure logic, time from the frames.

Positions come from each encoder's TPDO (COB-ID 0x180 + node, 6004h u32 little-endian, CiA 406);
heartbeats (0x700 + node) are watched and EMCY frames (0x080 + node) logged (frame formats:
drivers.canopen). The live driver (drivers.can_encoders) and the log replay (drivers.can_log) feed
the same decoder, so a replay runs the code a live session ran, deterministically.

Grouping, one reading per encoder into a consistent joint vector:
  * `mode=sync` — the TPDOs answering one SYNC (0x080) form the vector. Answers are matched to
    SYNCs by bus order (a node repeating starts the next SYNC's answers), tolerating up to 50 ms
    of adapter latency; a SYNC not answered by every node yields no pose (`incomplete`, a device
    drop), and answers older than 0.9 SYNC periods are not completed with the next SYNC's
    (`stale_runs`): a lost TPDO costs one pose and never mixes two instants into one.
  * `mode=event` — encoders send on their own timer; the newest reading of every node, all within
    `window_ms` of each other, form the vector; each reading is used once.
Time stamps: a sample's `host_time_ns` is when its positions were latched, not when they were read.
In sync mode that is the host time of the SYNC (sent by the driver, or received from another SYNC
producer), so the reply delay after a SYNC (1–34 ms on a real rig) does not smear the pose in time;
in event mode each node's latch clock is estimated from its receive times (drivers/can_latch.py),
less the frame's own wire time at the bus bitrate, and the sample carries the mean of the nodes'
estimates.

Counts become joint values (resolution, direction, zero, home; core.rig.counts_to_joints) and the
rig's forward kinematics (core.rig.rig_fk) gives the tool pose. A vector outside the joint limits
(+5 %) is refused (`out_of_limits`).

Faults, all counted in `stats()` and none fatal: wrong DLC, unknown COB-IDs (and extended /
remote / FD frames), error frames, bus-off (flagged in `bus_off` for the driver to re-open the
bus), a node whose heartbeat stops (after 2.5 heartbeat periods: the pose turns invalid — an
invalid sample is returned — and the node is named in `problems`), EMCY (logged, last 16 kept).
A node's boot-up heartbeat lands in `pending_starts` (the driver sends it NMT start).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from toolpuppet.core.rig import Rig, RigKernel

from . import canopen as co
from .can_latch import LatchClock, frame_bits
from .sample import ToolSample, invalid_sample

HEARTBEAT_TIMEOUT = 2.5      # heartbeat periods without one before a node counts as lost
SYNC_LATENCY_S = 0.05        # answers to a SYNC may reach us this long after it (adapter / host latency)
SYNC_PENDING_MAX = 16        # SYNCs awaiting answers kept at most

# SocketCAN error-frame classes (linux/can/error.h), carried in the error frame's id bits.
CAN_ERR_CLASSES = {0x01: "TX timeout", 0x02: "lost arbitration", 0x04: "controller problem",
                   0x08: "protocol violation", 0x10: "transceiver status", 0x20: "no ACK on transmission",
                   0x40: "bus-off", 0x80: "bus error", 0x100: "controller restarted"}
CAN_ERR_BUSOFF = 0x40


@dataclass
class NodeState:
    """What the decoder knows of one node: NMT state, newest reading, counters for the status."""

    node: int
    state: int | None = None          # last heartbeat state (None: never heard)
    last_heartbeat: float = math.nan  # frame timestamp of the last heartbeat
    last_pdo: float = math.nan
    counts: int | None = None
    pdos: int = 0
    heartbeats: int = 0
    bootups: int = 0
    lost: bool = False
    lost_events: int = 0
    emcy: int = 0
    active_emcy: str | None = None    # the node's EMCY error until its reset (code 0000h)

    def as_dict(self, now: float) -> dict:
        return {"state": co.STATES.get(self.state, "unknown") if self.state is not None else "never heard",
                "lost": self.lost, "heartbeat_age_s": round(now - self.last_heartbeat, 4)
                if math.isfinite(self.last_heartbeat) else None,
                "pdos": self.pdos, "heartbeats": self.heartbeats, "bootups": self.bootups,
                "lost_events": self.lost_events, "emcy": self.emcy, "active_emcy": self.active_emcy,
                "counts": self.counts}


FAULT_KEYS = ("wrong_dlc", "unknown_ids", "error_frames", "bus_off", "bad_frames", "out_of_limits", "emcy_errors")


@dataclass
class Group:
    """Readings being gathered into one joint vector."""

    index: int
    time: float                           # SYNC time (sync mode) or newest reading (event mode)
    counter: int | None = None
    readings: dict = field(default_factory=dict)   # node → (counts, timestamp)
    host_ns: int = 0                      # sync mode: the SYNC's host time
    latch_ns: dict = field(default_factory=dict)   # event mode: node → estimated latch host time


class CanDecoder:
    """CANopen frames of an encoder rig → ToolSamples (pure logic: time comes from the frames).

    `feed(msg, host_ns)` takes a python-can Message (or anything with arbitration_id, data,
    timestamp, is_error_frame, is_extended_id, is_remote_frame) and returns the samples it
    completes; `tick(now, host_ns)` advances the heartbeat watch to frame-clock time `now` (the
    live driver calls it between frames; `feed` calls it with each frame's timestamp).
    `pending_starts` collects nodes that sent a boot-up (the driver sends them NMT start).
    `on_group(seq, counts, q)` (optional) sees every joint vector used for a valid sample,
    `on_vector(seq, counts)` every complete vector before the limit check (encoder zeroing).
    """

    def __init__(self, rig: Rig, source: str = "", *, mode: str | None = None, window_ms: float | None = None,
                 heartbeat_ms: float | None = None, pdo: int | None = None) -> None:
        self.rig = rig
        self.kernel = RigKernel(rig)
        self.source = source
        self.mode = mode or rig.bus.mode
        if self.mode not in ("sync", "event"):
            raise ValueError(f"mode must be sync or event, not {self.mode!r}")
        self.window = (rig.bus.window_ms if window_ms is None else window_ms) * 1e-3
        self.heartbeat_s = (rig.bus.heartbeat_ms if heartbeat_ms is None else heartbeat_ms) * 1e-3
        self.pdo = pdo or rig.bus.pdo
        # sync mode: the answers to one SYNC span less than this (0.9 SYNC period)
        self.sync_span = 0.9 / rig.bus.sync_hz if getattr(rig.bus, "sync_hz", 0) else math.inf
        self.nodes = rig.nodes
        self._order = {n: i for i, n in enumerate(self.nodes)}
        self.node = {n: NodeState(n) for n in self.nodes}
        # a TPDO reaches us its own wire time after the latch at the soonest (4 data bytes, no stuff bits)
        self.tpdo_wire_ns = round(frame_bits(4) * 1e9 / rig.bus.bitrate)
        self.clock = {n: LatchClock(1.0 / max(1e-3, float(getattr(rig.bus, "pdo_hz", 100.0) or 100.0)))
                      for n in self.nodes}
        self.counters = {k: 0 for k in ("frames", "tpdo", "heartbeat", "emcy", "sync", "nmt", "sdo", "rpdo", "other",
                                        "groups", "incomplete", "startup_incomplete", "incomplete_while_down", "replaced", "out_of_window", "before_sync",
                                        "lost_nodes", "recoveries", "stale_runs", "unanswerable_syncs", "emcy_resets", *FAULT_KEYS)}
        self.unknown_seen: deque[int] = deque(maxlen=16)
        self.emcy_log: deque[str] = deque(maxlen=16)
        self.problems: deque[str] = deque(maxlen=16)
        self.events: deque[str] = deque(maxlen=16)      # recoveries: shown as events, never as errors
        self.notices: list[str] = []
        self.pending_starts: list[int] = []
        self._recent_incomplete: deque[float] = deque(maxlen=256)   # frame times of recent drops
        self.on_group = None
        self.on_vector = None       # (seq, counts) of every complete vector, before the limit check
        self.seq = -1
        self.sync_index = -1
        self.pending: deque = deque()      # SYNCs (index, time, counter) whose answers are awaited
        self.group: Group | None = None
        self.valid = False          # the newest sample pushed was valid
        self.bus_off = False        # set by a bus-off error frame; the driver clears it after a restart
        self._t0: float | None = None
        self._now = -math.inf
        self.last_host_ns = 0
        self._last_sample_ns = 0
        self.first_valid_seq: int | None = None

    # --- helpers ----------------------------------------------------------------------------------
    def _problem(self, text: str) -> None:
        self.problems.append(text)
        self.notices.append(text)

    def _event(self, text: str) -> None:
        """Something that is no fault (a recovery, an EMCY reset): never shown as an error."""
        self.events.append(text)
        self.notices.append(text)

    def take_notices(self) -> list[str]:
        """Problems and events since the last call (the live driver writes them into the session)."""
        out, self.notices = self.notices, []
        return out

    def _invalid(self, host_ns: int) -> list[ToolSample]:
        """One invalid sample when the pose stops being valid (consumers hold the last valid pose)."""
        if not self.valid:
            return []
        self.valid = False
        return [invalid_sample(max(self.seq, 0), self._stamp(host_ns), self.source)]

    def _stamp(self, host_ns: int) -> int:
        """A sample's host time, never before the previous sample's (a log's order may not be)."""
        self._last_sample_ns = max(int(host_ns), self._last_sample_ns)
        return self._last_sample_ns

    @property
    def lost_nodes(self) -> list[int]:
        return [n for n in self.nodes if self.node[n].lost]

    def reset_groups(self) -> None:
        """Forget a half-gathered vector and the SYNCs awaiting answers (the bus was re-opened)."""
        self.group = None
        self.pending.clear()

    # --- time -------------------------------------------------------------------------------------
    def tick(self, now: float, host_ns: int = 0) -> list[ToolSample]:
        """Heartbeat watch at frame-clock time `now`: a node silent for 2.5 periods is lost."""
        if self._t0 is None:
            self._t0 = now
        if now <= self._now:
            return []
        self._now = now
        limit = HEARTBEAT_TIMEOUT * self.heartbeat_s
        out: list[ToolSample] = []
        for n in self.nodes:
            st = self.node[n]
            if st.lost:
                continue
            last = st.last_heartbeat if math.isfinite(st.last_heartbeat) else self._t0
            if now - last > limit:
                st.lost = True
                st.lost_events += 1
                heard = [t for t in (st.last_pdo, st.last_heartbeat) if math.isfinite(t)]
                self._reclassify_incomplete(max(heard) if heard else -math.inf)
                self.counters["lost_nodes"] += 1
                what = "never heard" if not math.isfinite(st.last_heartbeat) else "heartbeat lost"
                self._problem(f"node {n} ({self.rig.joints[self._order[n]].name}): {what} "
                              f"(no heartbeat for {now - last:.3f} s, period {self.heartbeat_s:.3f} s); pose invalid")
                self.group = None
                out += self._invalid(host_ns)
        self._forget_unanswerable()
        return out

    # --- frames -----------------------------------------------------------------------------------
    def feed(self, msg, host_ns: int) -> list[ToolSample]:
        c = self.counters
        c["frames"] += 1
        ts = float(msg.timestamp)
        self.last_host_ns = host_ns
        out = self.tick(ts, host_ns)
        if msg.is_error_frame:
            return out + self._error_frame(msg, host_ns)
        if msg.is_extended_id or msg.is_remote_frame or getattr(msg, "is_fd", False):
            c["unknown_ids"] += 1
            self.unknown_seen.append(int(msg.arbitration_id) | (0x80000000 if msg.is_extended_id else 0))
            return out
        cob = int(msg.arbitration_id)
        data = bytes(msg.data[:msg.dlc]) if msg.data is not None else b""
        kind, node = co.classify(cob)
        try:
            if kind == "sync":
                counter = co.decode_sync(data)
                c["sync"] += 1
                out += self._sync(counter, ts, host_ns)
            elif node in self.node and kind == f"tpdo{self.pdo}":
                out += self._tpdo(node, co.decode_position(data), ts, host_ns)
            elif node in self.node and kind == "heartbeat":
                self._heartbeat(node, co.decode_heartbeat(data), ts)
            elif node in self.node and kind == "emcy":
                self._emcy(co.decode_emcy(node, data), ts)
            elif kind == "nmt":
                self._nmt(*co.decode_nmt(data))
                c["nmt"] += 1
            elif kind in ("sdo_tx", "sdo_rx"):
                c["sdo"] += 1
            elif kind.startswith("rpdo"):
                c["rpdo"] += 1
            elif kind.startswith("tpdo") and node in self.node:
                c["other"] += 1              # another TPDO of one of our encoders (not the position one)
            else:
                c["unknown_ids"] += 1
                if cob not in self.unknown_seen:
                    self.unknown_seen.append(cob)
        except co.FrameError as e:
            if kind in ("tpdo1", "tpdo2", "tpdo3", "tpdo4", "heartbeat", "emcy", "sync"):
                c["wrong_dlc"] += 1
            else:
                c["bad_frames"] += 1
            self._problem(f"0x{cob:03X} ({kind}{' node ' + str(node) if node else ''}): {e}")
        return out

    def _error_frame(self, msg, host_ns: int) -> list[ToolSample]:
        self.counters["error_frames"] += 1
        cls = int(msg.arbitration_id) & 0x1FFFFFFF
        names = [t for bit, t in CAN_ERR_CLASSES.items() if cls & bit] or ["unspecified"]
        self._problem(f"error frame: {', '.join(names)}")
        if cls & CAN_ERR_BUSOFF:
            self.counters["bus_off"] += 1
            self.bus_off = True
            self.group = None
            return self._invalid(host_ns)
        return []

    def _emcy(self, e: co.Emcy, ts: float) -> None:
        """An EMCY: an error (counted as a fault, shown as the last error until reset) or the
        node's error reset (code 0000h: no error any more), kept as an event."""
        st = self.node[e.node]
        self.counters["emcy"] += 1
        st.emcy += 1
        self.emcy_log.append(f"{ts:.6f} {e.text()}")
        if e.code == 0:
            self.counters["emcy_resets"] += 1
            was, st.active_emcy = st.active_emcy, None
            if was and self.problems and self.problems[-1] == was:
                self.problems[-1] = f"{was}; reset"       # the last error says it is over
            self._event(f"node {e.node}: EMCY reset" + (f" (was {was})" if was else ""))
        else:
            self.counters["emcy_errors"] += 1
            st.active_emcy = e.text()
            self._problem(e.text())

    def _heartbeat(self, node: int, state: int, ts: float) -> None:
        st = self.node[node]
        self.counters["heartbeat"] += 1
        st.heartbeats += 1
        st.last_heartbeat = ts
        if state == co.BOOTUP:
            st.bootups += 1
        if state in (co.BOOTUP, co.PREOPERATIONAL) and node not in self.pending_starts:
            self.pending_starts.append(node)     # boot-up, or back in pre-operational without one
        if state != st.state and state in (co.PREOPERATIONAL, co.STOPPED):
            self._problem(f"node {node} ({self.rig.joints[self._order[node]].name}): {co.STATES[state]}; "
                          f"it sends no PDOs until NMT start")
        st.state = state
        if st.lost:
            st.lost = False
            self.counters["recoveries"] += 1
            self._event(f"node {node}: heartbeat back ({co.STATES[state]})")
        self._forget_unanswerable()

    def _answering(self) -> bool:
        """Whether any node may answer a SYNC: not lost, and operational or not yet heard."""
        return any(not st.lost and st.state in (None, co.OPERATIONAL) for st in self.node.values())

    def _forget_unanswerable(self) -> None:
        """No node can answer the SYNCs awaiting answers: drop them, so that answers after an NMT
        start are matched with the SYNCs sent after it (not with ones from the silent span)."""
        if self.pending and not self._answering():
            self.pending.clear()

    def _nmt(self, command: int, target: int) -> None:
        """An NMT command on the bus (ours or another master's): the nodes' state follows it at once,
        before their next heartbeat says so."""
        state = {co.NMT_START: co.OPERATIONAL, co.NMT_STOP: co.STOPPED, co.NMT_PREOP: co.PREOPERATIONAL}.get(command)
        for n, st in self.node.items():
            if target in (0, n):
                st.state = state if state is not None else co.BOOTUP
        self._forget_unanswerable()

    def _sync(self, counter: int | None, ts: float, host_ns: int) -> list[ToolSample]:
        if self.mode != "sync":
            return []
        self.sync_index += 1
        if not self._answering():
            self.counters["unanswerable_syncs"] += 1
            return []
        self.pending.append((self.sync_index, ts, counter, host_ns))
        out: list[ToolSample] = []
        while len(self.pending) > SYNC_PENDING_MAX:
            self.pending.popleft()
            out += self._incomplete(host_ns)
        return out

    def _incomplete(self, host_ns: int) -> list[ToolSample]:
        """A SYNC that got no complete answer: no pose. A drop only while every node is up: at
        start-up, and while a node is lost or not operational (a fault the status names), they are
        counted apart, as event mode counts no drop for the same fault."""
        if self.first_valid_seq is None:
            key = "startup_incomplete"
        elif any(st.lost or st.state not in (None, co.OPERATIONAL) for st in self.node.values()):
            key = "incomplete_while_down"
        else:
            key = "incomplete"
            self._recent_incomplete.append(self._now)
        self.counters[key] += 1
        return self._invalid(host_ns)

    def _reclassify_incomplete(self, since: float) -> None:
        """A node just found lost was already silent since `since`: the SYNCs it left unanswered
        before the heartbeat watch noticed are part of that fault, not drops."""
        moved = sum(1 for t in self._recent_incomplete if t > since)
        if moved:
            self.counters["incomplete"] -= moved
            self.counters["incomplete_while_down"] += moved
            self._recent_incomplete = deque((t for t in self._recent_incomplete if t <= since), maxlen=256)

    def _sync_round(self, node: int, counts: int, ts: float, host_ns: int) -> list[ToolSample]:
        """Sync mode. Frames keep their bus order, and on the bus every node answers SYNC k before
        SYNC k+1 goes out, so the answers to one SYNC are a run in which no node repeats: a node
        that repeats starts the next SYNC's run (the previous one stays incomplete). Each run is
        matched with the oldest SYNC sent or seen within SYNC_LATENCY_S before it (host-side
        latency, e.g. a USB adapter, can put our next SYNC ahead of the answers to the last)."""
        c = self.counters
        out: list[ToolSample] = []
        g = self.group
        if g is not None and node in g.readings:
            c["replaced"] += 1
            self.group = g = None
            out += self._incomplete(host_ns)
        elif g is not None and ts - min(t for _, t in g.readings.values()) > self.sync_span:
            # answers to one SYNC come as a burst; a reading a SYNC period after the run began is the
            # next SYNC's (this SYNC's answer from that node was lost): no vector mixing two SYNCs
            c["stale_runs"] += 1
            self.group = g = None
            out += self._incomplete(host_ns)
        if g is None:
            while self.pending and ts - self.pending[0][1] > SYNC_LATENCY_S:
                self.pending.popleft()
                out += self._incomplete(host_ns)
            if not self.pending:
                c["before_sync"] += 1
                return out
            index, t_sync, counter, sync_ns = self.pending.popleft()
            self.seq = index
            g = self.group = Group(index, t_sync, counter, host_ns=sync_ns)
        g.readings[node] = (counts, ts)
        if len(g.readings) == len(self.nodes):
            self.group = None
            out += self._complete(g, g.time, g.host_ns or host_ns)
        return out

    def _tpdo(self, node: int, counts: int, ts: float, host_ns: int) -> list[ToolSample]:
        c = self.counters
        c["tpdo"] += 1
        st = self.node[node]
        st.pdos += 1
        st.counts = counts
        st.last_pdo = ts
        if self.mode == "sync":
            return self._sync_round(node, counts, ts, host_ns)
        latch_ns = self.clock[node].update(host_ns) - self.tpdo_wire_ns
        # event mode: newest reading per node, all within the window of the newest
        g = self.group
        if g is None:
            g = self.group = Group(self.seq + 1, ts)
        for n in [n for n, (_, t) in g.readings.items() if ts - t > self.window]:
            del g.readings[n]
            g.latch_ns.pop(n, None)
            c["out_of_window"] += 1
        if node in g.readings:
            c["replaced"] += 1
        g.readings[node] = (counts, ts)
        g.latch_ns[node] = latch_ns
        if len(g.readings) < len(self.nodes):
            return []
        self.seq += 1
        g.index = self.seq
        self.group = None
        return self._complete(g, ts, round(sum(g.latch_ns.values()) / len(g.latch_ns)))

    def _complete(self, g: Group, t: float, host_ns: int) -> list[ToolSample]:
        readings = g.readings
        g.readings = None                    # used once
        if self.lost_nodes:
            return []
        counts = [readings[n][0] for n in self.nodes]
        if self.on_vector is not None:
            self.on_vector(g.index, counts)
        q = self.kernel.counts_to_joints(counts)
        if not self.kernel.within_limits(q):
            self.counters["out_of_limits"] += 1
            bad = [j.name for j, v, (lo, hi) in zip(self.rig.joints, q, self.kernel.limits) if not lo <= v <= hi]
            self._problem(f"joint vector {g.index} outside the limits of {', '.join(bad)}; refused")
            return self._invalid(host_ns)
        pos, quat = self.kernel.fk(q)
        self.counters["groups"] += 1
        self.valid = True
        if self.first_valid_seq is None:
            self.first_valid_seq = g.index
        if self.on_group is not None:
            self.on_group(g.index, counts, q)
        return [ToolSample(np.array(pos), np.array(quat), True, g.index, t, self._stamp(host_ns), self.source)]

    # --- status -----------------------------------------------------------------------------------
    @property
    def faults(self) -> int:
        return sum(self.counters[k] for k in FAULT_KEYS)

    @property
    def device_drops(self) -> int:
        return self.counters["incomplete"]

    def stats(self) -> dict:
        now = self._now if math.isfinite(self._now) else 0.0
        d = dict(self.counters)
        d.update(mode=self.mode, nodes={n: self.node[n].as_dict(now) for n in self.nodes},
                 lost_nodes=self.lost_nodes, unknown_ids_seen=[f"0x{i:03X}" for i in self.unknown_seen],
                 emcy_log=list(self.emcy_log), problems=list(self.problems)[-8:], events=list(self.events)[-8:],
                 active_emcy={n: st.active_emcy for n, st in self.node.items() if st.active_emcy},
                 heartbeat_timeout_s=HEARTBEAT_TIMEOUT * self.heartbeat_s, window_s=self.window)
        return d

