"""CAN bus encoder rig driver (CANopen, CiA 406) over python-can: encoders → joint vector → tool pose.

    can://virtual/rig0?rig=drill_rail                        (python-can's in-process virtual bus)
    can://socketcan/can0?bitrate=500000&rig=measuring_arm6
    can://slcan//dev/ttyACM0?bitrate=500000&sleep_after_open=0   (Lawicel/SLCAN USB adapters, a pty)
    can://pcan/PCAN_USBBUS1?bitrate=1000000&nodes=1,2,3,4&mode=event&window_ms=2
    can://log/replay_logs/can_drill?speed=max               (a recorded session directory)
    can://log//data/capture.log?rig=drill_rail&speed=1      (a candump -l / Vector .asc capture)

Any python-can interface is opened by name: `can://<interface>/<channel>?…`. At start the driver
sends NMT "start remote node" to each of the rig's nodes (and again to a node that reboots);
positions come from each encoder's TPDO (COB-ID 0x180 + node, 6004h u32 little-endian, CiA 406);
heartbeats (0x700 + node) are watched and EMCY frames (0x080 + node) logged.

Grouping, one reading per encoder into a consistent joint vector:
  * `mode=sync` — the TPDOs answering one SYNC (0x080) form the vector; the driver is the SYNC
    producer at `sync` Hz (`sync=0`: another node produces it). Answers are matched to SYNCs by
    bus order (a node repeating starts the next SYNC's answers), tolerating up to 50 ms of
    adapter latency; a SYNC not answered by every node yields no pose (`incomplete`, a device
    drop).
  * `mode=event` — encoders send on their own timer; the newest reading of every node, all within
    `window_ms` of each other, form the vector; each reading is used once.
Counts become joint values (resolution, direction, zero, home; core.rig.counts_to_joints) and the
rig's forward kinematics (core.rig.rig_fk) gives the tool pose. A vector outside the joint limits
(+5 %) is refused (`out_of_limits`).

Faults, all counted in `status().detail` and none fatal: wrong DLC, unknown COB-IDs (and
extended / remote / FD frames), error frames, bus-off (the bus is re-opened with back-off), a
vanished interface (re-opened with back-off), a node whose heartbeat stops (after 2.5 heartbeat
periods: the pose turns invalid — an invalid sample is pushed — and the status names the node),
EMCY (logged, last 16 kept). A node's boot-up heartbeat gets a new NMT start.

The decoding is `CanDecoder` (frames → samples, no I/O, time taken from the frames), shared by
the live driver and the log replay (`can://log/…`, python-can's LogReader), so a replay runs the
code a live session ran, deterministically. Recording (`record_to`) writes every frame received
or sent to `can.log` (candump format, python-can's Logger) in the session directory, beside the
manifest stream entry (kind `can-frames`, with the rig file's text) and a `can.tprec` of
connection events.
"""

from __future__ import annotations

import math
import os
import threading
import time
import tomllib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolpuppet.core.errors import ConfigError
from toolpuppet.core.rig import LIMIT_MARGIN_DEFAULT, Rig, RigKernel, rig_from_dict

from . import canopen as co
from .base import Driver, Option, SourceError
from .sample import ToolSample, invalid_sample

RIGS_DIR = Path(__file__).resolve().parent.parent / "calibration" / "rigs"
DEFAULT_RIG = "drill_rail"
LIMIT_MARGIN = LIMIT_MARGIN_DEFAULT   # fraction of a joint's span a reading may exceed its limits by
HEARTBEAT_TIMEOUT = 2.5      # heartbeat periods without one before a node counts as lost
SYNC_LATENCY_S = 0.05        # answers to a SYNC may reach us this long after it (adapter / host latency)
SYNC_PENDING_MAX = 16        # SYNCs awaiting answers kept at most
LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".log.gz", ".asc.gz")

# SocketCAN error-frame classes (linux/can/error.h), carried in the error frame's id bits.
CAN_ERR_CLASSES = {0x01: "TX timeout", 0x02: "lost arbitration", 0x04: "controller problem",
                   0x08: "protocol violation", 0x10: "transceiver status", 0x20: "no ACK on transmission",
                   0x40: "bus-off", 0x80: "bus error", 0x100: "controller restarted"}
CAN_ERR_BUSOFF = 0x40

INSTALL_HINTS = {
    "socketcan": "a Linux SocketCAN interface that exists and is up (sudo ip link set can0 up type can bitrate "
                 "500000); this kernel may lack the CAN modules (modprobe can_raw, vcan for a virtual one)",
    "slcan": "the adapter's serial device (e.g. /dev/ttyACM0, COM5) and pyserial; check the path and permissions "
             "(Linux: the dialout group)",
    "pcan": "PEAK's PCAN-Basic library (Linux: libpcanbasic from peak-system.com; Windows: PCAN-Basic DLL)",
    "kvaser": "Kvaser CANlib (the Kvaser Drivers for Windows or the linuxcan package)",
    "vector": "the Vector XL Driver Library (vxlapi) and a configured application channel",
    "ixxat": "the IXXAT VCI driver (HMS)",
    "gs_usb": "pip install gs_usb pyusb, plus libusb and udev permissions for the candleLight adapter",
    "neovi": "pip install python-ics and Intrepid's libicsneo",
    "virtual": "nothing (it is built into python-can)",
}


# --- rig files ---------------------------------------------------------------------------------------
def rig_names(directory: Path = RIGS_DIR) -> list[str]:
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def resolve_rig(name: str, directory: Path = RIGS_DIR) -> Path:
    """A rig name from calibration/rigs (`drill_rail` or `drill-rail`) or the path of a rig file."""
    path = Path(name)
    if path.suffix == ".toml" or path.exists():
        return path
    cand = Path(directory) / f"{name.replace('-', '_')}.toml"
    if not cand.exists():
        raise ConfigError(None, f"no rig named {name!r}; rigs are {', '.join(rig_names(directory))} "
                          "(or give the path of a rig .toml file)")
    return cand


def rig_from_text(text: str, file: str | None = None) -> Rig:
    """Parse and validate a rig description; errors name the file, key and reason."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(None, f"not valid TOML ({e})", file=file) from None
    try:
        return rig_from_dict(data)
    except ConfigError as e:
        if e.file or file is None:
            raise
        raise e.with_file(file) from None


def load_rig(name: str | os.PathLike, directory: Path = RIGS_DIR) -> tuple[Rig, Path, str]:
    """(rig, file path, file text) for a rig name or file."""
    path = resolve_rig(str(name), directory)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(None, "file not found", file=str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(None, f"cannot read: {e}", file=str(path)) from None
    return rig_from_text(text, str(path)), path, text


# --- the decoder: frames → samples -------------------------------------------------------------------
@dataclass
class NodeState:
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

    def as_dict(self, now: float) -> dict:
        return {"state": co.STATES.get(self.state, "unknown") if self.state is not None else "never heard",
                "lost": self.lost, "heartbeat_age_s": round(now - self.last_heartbeat, 4)
                if math.isfinite(self.last_heartbeat) else None,
                "pdos": self.pdos, "heartbeats": self.heartbeats, "bootups": self.bootups,
                "lost_events": self.lost_events, "emcy": self.emcy, "counts": self.counts}


FAULT_KEYS = ("wrong_dlc", "unknown_ids", "error_frames", "bus_off", "bad_frames", "out_of_limits")


@dataclass
class Group:
    """Readings being gathered into one joint vector."""

    index: int
    time: float                           # SYNC time (sync mode) or newest reading (event mode)
    counter: int | None = None
    readings: dict = field(default_factory=dict)   # node → (counts, timestamp)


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
        self.nodes = rig.nodes
        self._order = {n: i for i, n in enumerate(self.nodes)}
        self.node = {n: NodeState(n) for n in self.nodes}
        self.counters = {k: 0 for k in ("frames", "tpdo", "heartbeat", "emcy", "sync", "nmt", "sdo", "rpdo", "other",
                                        "groups", "incomplete", "startup_incomplete", "replaced", "out_of_window", "before_sync",
                                        "lost_nodes", "recoveries", *FAULT_KEYS)}
        self.unknown_seen: deque[int] = deque(maxlen=16)
        self.emcy_log: deque[str] = deque(maxlen=16)
        self.problems: deque[str] = deque(maxlen=16)
        self.pending_starts: list[int] = []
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
        self.first_valid_seq: int | None = None

    # --- helpers ----------------------------------------------------------------------------------
    def _problem(self, text: str) -> None:
        self.problems.append(text)

    def _invalid(self, host_ns: int) -> list[ToolSample]:
        """One invalid sample when the pose stops being valid (consumers hold the last valid pose)."""
        if not self.valid:
            return []
        self.valid = False
        return [invalid_sample(max(self.seq, 0), host_ns, self.source)]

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
                self.counters["lost_nodes"] += 1
                what = "never heard" if not math.isfinite(st.last_heartbeat) else "heartbeat lost"
                self._problem(f"node {n} ({self.rig.joints[self._order[n]].name}): {what} "
                              f"(no heartbeat for {now - last:.3f} s, period {self.heartbeat_s:.3f} s); pose invalid")
                self.group = None
                out += self._invalid(host_ns)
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
                e = co.decode_emcy(node, data)
                c["emcy"] += 1
                self.node[node].emcy += 1
                self.emcy_log.append(f"{ts:.6f} {e.text()}")
            elif kind == "nmt":
                co.decode_nmt(data)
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

    def _heartbeat(self, node: int, state: int, ts: float) -> None:
        st = self.node[node]
        self.counters["heartbeat"] += 1
        st.heartbeats += 1
        st.last_heartbeat = ts
        if state == co.BOOTUP:
            st.bootups += 1
            if node not in self.pending_starts:
                self.pending_starts.append(node)
        st.state = state
        if st.lost:
            st.lost = False
            self.counters["recoveries"] += 1
            self._problem(f"node {node}: heartbeat back ({co.STATES[state]})")

    def _sync(self, counter: int | None, ts: float, host_ns: int) -> list[ToolSample]:
        if self.mode != "sync":
            return []
        self.sync_index += 1
        self.pending.append((self.sync_index, ts, counter))
        out: list[ToolSample] = []
        while len(self.pending) > SYNC_PENDING_MAX:
            self.pending.popleft()
            out += self._incomplete(host_ns)
        return out

    def _incomplete(self, host_ns: int) -> list[ToolSample]:
        """A SYNC that got no complete answer: no pose (start-up ones are counted apart)."""
        self.counters["incomplete" if self.first_valid_seq is not None else "startup_incomplete"] += 1
        return self._invalid(host_ns)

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
        if g is None:
            while self.pending and ts - self.pending[0][1] > SYNC_LATENCY_S:
                self.pending.popleft()
                out += self._incomplete(host_ns)
            if not self.pending:
                c["before_sync"] += 1
                return out
            index, t_sync, counter = self.pending.popleft()
            self.seq = index
            g = self.group = Group(index, t_sync, counter)
        g.readings[node] = (counts, ts)
        if len(g.readings) == len(self.nodes):
            self.group = None
            out += self._complete(g, g.time, host_ns)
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
        # event mode: newest reading per node, all within the window of the newest
        g = self.group
        if g is None:
            g = self.group = Group(self.seq + 1, ts)
        for n in [n for n, (_, t) in g.readings.items() if ts - t > self.window]:
            del g.readings[n]
            c["out_of_window"] += 1
        if node in g.readings:
            c["replaced"] += 1
        g.readings[node] = (counts, ts)
        if len(g.readings) < len(self.nodes):
            return []
        self.seq += 1
        g.index = self.seq
        self.group = None
        return self._complete(g, ts, host_ns)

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
        return [ToolSample(np.array(pos), np.array(quat), True, g.index, t, host_ns, self.source)]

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
                 emcy_log=list(self.emcy_log), problems=list(self.problems)[-8:],
                 heartbeat_timeout_s=HEARTBEAT_TIMEOUT * self.heartbeat_s, window_s=self.window)
        return d


# --- URI options -------------------------------------------------------------------------------------
def _nodes(text: str) -> tuple[int, ...]:
    v = tuple(int(x, 0) for x in text.split(",") if x.strip())
    if not v or not all(1 <= n <= 127 for n in v) or len(set(v)) != len(v):
        raise ValueError("needs distinct node ids 1..127, comma-separated, one per rig joint in joint order")
    return v


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError("needs 1 or 0")


def _speed(text: str) -> float:
    if text in ("max", "fast"):
        return math.inf
    v = float(text)
    if not v > 0:
        raise ValueError("must be > 0, or max")
    return v


def _nonneg(text: str) -> float:
    v = float(text)
    if not (v >= 0 and math.isfinite(v)):
        raise ValueError("must be a finite number ≥ 0")
    return v


def _pos(text: str) -> float:
    v = float(text)
    if not (v > 0 and math.isfinite(v)):
        raise ValueError("must be a finite number > 0")
    return v


COMMON_OPTIONS = {
    "rig": Option(str, DEFAULT_RIG, "rig description: a name from calibration/rigs or a .toml path"),
    "nodes": Option(_nodes, None, "node ids per joint, in joint order (default: the rig file's)"),
    "mode": Option(str, None, "sync (TPDOs answer SYNC) or event (encoders' own timer)", ("sync", "event")),
    "window_ms": Option(_nonneg, None, "event mode: one joint vector spans at most this long"),
    "heartbeat_ms": Option(_pos, None, "the nodes' heartbeat period (lost after 2.5 periods)"),
    "pdo": Option(int, None, "TPDO number carrying 6004h, 1..4", ("1", "2", "3", "4")),
}


def _rig_with_nodes(rig: Rig, nodes) -> Rig:
    if nodes is None:
        return rig
    if len(nodes) != rig.n:
        raise SourceError(f"nodes= gives {len(nodes)} node ids but rig {rig.name} has {rig.n} joints "
                          f"({', '.join(j.name for j in rig.joints)})")
    from dataclasses import replace
    return replace(rig, joints=tuple(replace(j, node=n) for j, n in zip(rig.joints, nodes)))


def _load_rig_option(name: str) -> tuple[Rig, str]:
    try:
        rig, path, text = load_rig(name)
    except ConfigError as e:
        raise SourceError(f"can:// rig: {e}") from None
    return rig, text


def split_target(target: str) -> tuple[str, str]:
    interface, sep, channel = target.partition("/")
    if not interface or not sep or not channel:
        raise SourceError(f"can:// needs <interface>/<channel>, e.g. can://socketcan/can0, can://virtual/rig0, "
                          f"can://slcan//dev/ttyACM0 or can://log/<session dir or .log file>; got {target!r}")
    return interface.lower(), channel


class CanEncoderSource(Driver):
    """`can://<interface>/<channel>?…` — a live CANopen encoder rig (module docstring)."""

    scheme = "can"
    usage = ("can://<interface>/<channel>?bitrate=N&rig=NAME&nodes=1,2,…&mode=sync|event&sync=HZ"
             " | can://log/<session dir or .log/.asc>?speed=1|max")
    options = {
        **COMMON_OPTIONS,
        "bitrate": Option(int, None, "bit/s (default: the rig file's); not used by virtual"),
        "sync": Option(_nonneg, None, "sync mode: produce SYNC at this rate, Hz (0 = another node produces it)"),
        "sync_counter": Option(_bool, False, "send the SYNC counter byte (1..240)"),
        "nmt": Option(str, "start", "start: send NMT start to the nodes at open and on boot-up; none: never",
                      ("start", "none")),
        "retry_max": Option(_pos, 2.0, "longest wait between re-open attempts, seconds"),
        "sleep_after_open": Option(_nonneg, None, "slcan: seconds to wait after opening the port (python-can: 2)"),
        "tty_baudrate": Option(int, None, "slcan: serial baud of the adapter"),
        "receive_own_messages": Option(_bool, False, "python-can bus option"),
    }

    def __init__(self, interface: str, channel: str, rig: Rig, *, rig_text: str = "", bitrate: int | None = None,
                 mode: str | None = None, sync_hz: float | None = None, sync_counter: bool = False,
                 window_ms: float | None = None, heartbeat_ms: float | None = None, pdo: int | None = None,
                 nmt: str = "start", retry_max: float = 2.0, bus_kwargs: dict | None = None,
                 name: str | None = None) -> None:
        super().__init__(name or f"can://{interface}/{channel}")
        self.interface, self.channel, self.rig, self.rig_text = interface, channel, rig, rig_text
        self.bitrate = bitrate or rig.bus.bitrate
        self.decoder = CanDecoder(rig, self.name, mode=mode, window_ms=window_ms, heartbeat_ms=heartbeat_ms, pdo=pdo)
        self.mode = self.decoder.mode
        self.sync_hz = (rig.bus.sync_hz if sync_hz is None else sync_hz) if self.mode == "sync" else 0.0
        self.sync_counter = sync_counter
        self.nmt = nmt
        self.retry_max = retry_max
        self.bus_kwargs = dict(bus_kwargs or {})
        self.bus = None
        self._lock = threading.Lock()
        self._logger = None
        self._io_errors = 0
        self.counts = {"sync_sent": 0, "nmt_sent": 0, "send_errors": 0, "bus_restarts": 0, "opens": 0,
                       "open_failures": 0, "vanished": 0, "sync_late": 0}
        self._counter = 0

    @classmethod
    def from_uri(cls, uri, **_context):
        interface, channel = split_target(uri.target)
        if interface == "log":
            return CanLogSource.from_uri(uri)
        o = cls.parse_options(uri.query)
        rig, text = _load_rig_option(o["rig"])
        rig = _rig_with_nodes(rig, o["nodes"])
        kw = {"receive_own_messages": o["receive_own_messages"]} if o["receive_own_messages"] else {}
        if o["sleep_after_open"] is not None:
            kw["sleep_after_open"] = o["sleep_after_open"]
        if o["tty_baudrate"] is not None:
            kw["tty_baudrate"] = o["tty_baudrate"]
        if kw.keys() & {"sleep_after_open", "tty_baudrate"} and interface != "slcan":
            raise SourceError("sleep_after_open and tty_baudrate are slcan options")
        return cls(interface, channel, rig, rig_text=text, bitrate=o["bitrate"], mode=o["mode"], sync_hz=o["sync"],
                   sync_counter=o["sync_counter"], window_ms=o["window_ms"], heartbeat_ms=o["heartbeat_ms"],
                   pdo=int(o["pdo"]) if o["pdo"] else None, nmt=o["nmt"], retry_max=o["retry_max"],
                   bus_kwargs=kw, name=uri.text)

    # --- recording ------------------------------------------------------------------------------
    def record_to(self, recorder) -> None:
        """Record every frame (received and sent) to `can.log` (candump format) in the session."""
        import can
        self.recorder = recorder.open_stream(
            "can", "can-frames", uri=self.name, interface=self.interface, channel=self.channel,
            bitrate=self.bitrate, log="can.log", log_format="candump", rig=self.rig.name, rig_toml=self.rig_text,
            nodes=list(self.rig.nodes), mode=self.mode, sync_hz=self.sync_hz,
            window_ms=self.decoder.window * 1e3, heartbeat_ms=self.decoder.heartbeat_s * 1e3, pdo=self.decoder.pdo)
        self._logger = can.Logger(str(Path(recorder.dir) / "can.log"))

    def stop_recording(self) -> None:
        lg, self._logger = self._logger, None
        super().stop_recording()
        if lg is not None:
            lg.stop()

    def _log(self, msg) -> None:
        lg = self._logger
        if lg is not None:
            try:
                lg.on_message_received(msg)
            except (OSError, ValueError) as e:
                self._logger = None
                self._io_error(f"recording stopped: {e}")

    def _event(self, text: str) -> None:
        if self.recorder is not None:
            self.recorder.event(text, time.monotonic_ns())

    # --- bus ------------------------------------------------------------------------------------
    def _make_bus(self):
        import can
        kw = dict(self.bus_kwargs)
        if self.interface != "virtual":
            kw["bitrate"] = self.bitrate
        return can.Bus(interface=self.interface, channel=self.channel, **kw)

    def _connect(self) -> None:
        try:
            bus = self._make_bus()
        except Exception as e:  # python-can raises CanError, OSError, ImportError, NameError … by interface
            self.counts["open_failures"] += 1
            raise SourceError(interface_error_message(self.interface, self.channel, e)) from None
        with self._lock:
            self.bus = bus
        self.counts["opens"] += 1
        self.decoder.reset_groups()
        self._event(f"connected {self.interface}/{self.channel} bitrate={self.bitrate}")
        if self.nmt == "start":
            for n in self.rig.nodes:
                self._send(*co.nmt_frame(co.NMT_START, n))
        self._next_sync = time.time()

    def _open(self) -> None:
        self._connect()

    def _drop_bus(self, why: str) -> None:
        with self._lock:
            bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:
                pass
        self._io_error(why)
        self._set_state("disconnected")
        self._event(f"disconnected: {why}")
        self.decoder.reset_groups()
        for s in self.decoder._invalid(time.monotonic_ns()):
            self._emit(s)

    def _send(self, cob: int, data: bytes) -> bool:
        """Send one frame; it goes through the decoder and the recording like a received one."""
        import can
        bus = self.bus
        if bus is None:
            return False
        msg = can.Message(arbitration_id=cob, is_extended_id=False, data=data, is_rx=False,
                          channel=self.channel, timestamp=time.time())
        try:
            bus.send(msg, timeout=0.05)
        except Exception as e:   # CanOperationError, OSError, SerialException …
            self.counts["send_errors"] += 1
            self._send_failed = f"send 0x{cob:03X} failed: {type(e).__name__}: {e}"
            return False
        if cob == co.SYNC_ID:
            self.counts["sync_sent"] += 1
        elif cob == co.NMT_ID:
            self.counts["nmt_sent"] += 1
        self._log(msg)
        for s in self.decoder.feed(msg, time.monotonic_ns()):
            self._emit(s)
        return True

    _send_failed = ""

    def _io_error(self, text: str) -> None:
        self._io_errors += 1
        super()._error(text)

    def _run(self, stop: threading.Event) -> None:
        backoff = 0.05
        period = 1.0 / self.sync_hz if self.sync_hz > 0 else math.inf
        self._next_sync = time.time()
        last_flush = time.monotonic()
        dec = self.decoder
        while not stop.is_set():
            if self.bus is None:
                if stop.wait(backoff):
                    break
                try:
                    self._connect()
                except SourceError as e:
                    self._last_error = str(e).splitlines()[0]
                    backoff = min(backoff * 2.0, self.retry_max)
                    continue
                backoff = 0.05
                self._set_state("connected")
                continue
            now = time.time()
            if now >= self._next_sync:
                if self.sync_counter:
                    self._counter = co.next_sync_counter(self._counter)
                self._send(*co.sync_frame(self._counter if self.sync_counter else None))
                self._next_sync += period
                if self._next_sync < now:
                    self.counts["sync_late"] += 1
                    self._next_sync = now + period
            timeout = max(0.0, min(self._next_sync - time.time(), 0.02))
            try:
                msg = self.bus.recv(timeout)
            except Exception as e:  # the interface vanished (unplugged adapter, closed bus, I/O error)
                if stop.is_set():
                    break
                self.counts["vanished"] += 1
                self._drop_bus(f"receive failed: {type(e).__name__}: {e}")
                continue
            host_ns = time.monotonic_ns()
            if msg is not None:
                self._log(msg)
                for s in dec.feed(msg, host_ns):
                    self._emit(s)
            else:
                for s in dec.tick(time.time(), host_ns):
                    self._emit(s)
            if self._send_failed:
                why, self._send_failed = self._send_failed, ""
                self.counts["vanished"] += 1
                self._drop_bus(why)
                continue
            if dec.bus_off:
                dec.bus_off = False
                self.counts["bus_restarts"] += 1
                self._drop_bus("bus-off: re-opening the interface")
                continue
            if dec.pending_starts:
                nodes, dec.pending_starts = dec.pending_starts, []
                if self.nmt == "start":
                    for n in nodes:
                        self._send(*co.nmt_frame(co.NMT_START, n))
            if self._logger is not None and time.monotonic() - last_flush > 0.25:
                last_flush = time.monotonic()
                self._flush_log()

    def _flush_log(self) -> None:
        lg = self._logger
        f = getattr(lg, "file", None)
        if f is not None:
            try:
                f.flush()
            except (OSError, ValueError):
                pass

    def _close(self) -> None:
        with self._lock:
            bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:
                pass
        if self._logger is not None:
            lg, self._logger = self._logger, None
            try:
                lg.stop()
            except (OSError, ValueError):
                pass

    # --- status ---------------------------------------------------------------------------------
    def status(self):
        self._errors = self.decoder.faults + self._io_errors
        self._device_drops = self.decoder.device_drops
        if self.decoder.problems and self.decoder.problems[-1] != getattr(self, "_shown_problem", None):
            self._shown_problem = self.decoder.problems[-1]
            self._last_error = self._shown_problem
        lost = self.decoder.lost_nodes
        if lost:
            self._last_error = (f"node{'s' if len(lost) > 1 else ''} {', '.join(map(str, lost))} lost "
                                f"(no heartbeat); pose invalid")
        return super().status()

    def extra_status(self) -> dict:
        d = self.decoder.stats()
        d.update(self.counts, interface=self.interface, channel=self.channel, bitrate=self.bitrate,
                 rig=self.rig.name, sync_hz=self.sync_hz, io_errors=self._io_errors)
        return d


def interface_error_message(interface: str, channel: str, exc: BaseException) -> str:
    """What failed, and what to install or check for that python-can interface."""
    import can
    known = sorted(can.VALID_INTERFACES)
    lines = [f"cannot open CAN interface {interface!r} channel {channel!r}: {type(exc).__name__}: {exc}"]
    if interface not in known and interface != "log":
        lines.append(f"python-can has no interface {interface!r}; interfaces: {', '.join(known)}")
    else:
        hint = INSTALL_HINTS.get(interface, f"the driver/library python-can's {interface!r} interface needs "
                                            "(python-can docs, 'Hardware Interfaces')")
        lines.append(f"needs: {hint}")
    return "\n  ".join(lines)


# --- replay of a recorded session or a standard log ---------------------------------------------------
def _safe_log_name(name) -> bool:
    return (isinstance(name, str) and "/" not in name and "\\" not in name and not name.startswith(".")
            and name.lower().endswith(LOG_SUFFIXES))


def open_replay_stream(directory: str, stream: dict, *, speed: float = 1.0, name: str | None = None):
    """`replay://DIR` of a CAN session (drivers.session.REPLAY_KINDS, kind `can-frames`): the
    session's log through CanDecoder with the rig, nodes and mode kept in the manifest, as
    `can://log/DIR` does."""
    return CanLogSource(directory, None, speed=speed, name=name)


class CanLogSource(Driver):
    """`can://log/<session dir | .log | .asc …>?speed=1|max&rig=…` — frames from a log through CanDecoder.

    A session directory (recorded by `record_to`) brings its own rig (the rig file's text kept in
    the manifest), nodes and mode; a bare log (candump -l, Vector ASC, …) uses the URI options.
    speed=max replays as fast as possible with host times derived from the frame timestamps, so
    two replays give identical samples; speed=1 paces at recorded time (host times shifted onto
    the current clock).
    """

    scheme = "can"
    usage = "can://log/<session dir or log file>?speed=1|max&rig=NAME"
    options = {**COMMON_OPTIONS, "speed": Option(_speed, 1.0, "playback speed, or max")}

    def __init__(self, path: str, rig: Rig | None = None, *, speed: float = 1.0, mode=None, window_ms=None,
                 heartbeat_ms=None, pdo=None, name: str | None = None) -> None:
        super().__init__(name or f"can://log/{path}")
        self.path = Path(path)
        self.speed = speed
        self.manifest: dict | None = None
        self.log_path = self.path
        self.base_ns: int | None = None
        self.t_unix0: float | None = None
        opts = dict(mode=mode, window_ms=window_ms, heartbeat_ms=heartbeat_ms, pdo=pdo)
        if self.path.is_dir():
            from .session import SessionError, read_manifest
            try:
                self.manifest = m = read_manifest(self.path)
            except SessionError as e:
                raise SourceError(str(e)) from None
            streams = [s for s in m["streams"] if s.get("kind") == "can-frames"]
            if not streams:
                kinds = ", ".join(f"{s['name']} ({s['kind']})" for s in m["streams"]) or "none"
                raise SourceError(f"{self.path}: no can-frames stream (streams: {kinds})")
            st = streams[0]
            if not _safe_log_name(st.get("log")):
                raise SourceError(f"{self.path}: manifest log file name {st.get('log')!r} refused "
                                  f"(must be a plain name ending {', '.join(LOG_SUFFIXES)})")
            self.log_path = self.path / st["log"]
            if rig is None:
                rig = rig_from_text(str(st.get("rig_toml", "")), f"{self.path}/manifest.json rig_toml") \
                    if st.get("rig_toml") else _load_rig_option(str(st.get("rig", DEFAULT_RIG)))[0]
                if st.get("nodes"):
                    rig = _rig_with_nodes(rig, tuple(int(n) for n in st["nodes"]))
            for k in ("mode", "window_ms", "heartbeat_ms", "pdo"):
                if opts[k] is None and st.get(k) is not None:
                    opts[k] = st[k]
            try:
                self.base_ns = int(m["start_monotonic_ns"])
                self.t_unix0 = float(m["start_unix"])
            except (KeyError, TypeError, ValueError):
                self.base_ns = None
        if rig is None:
            rig = _load_rig_option(DEFAULT_RIG)[0]
        self.rig = rig
        try:
            self.decoder = CanDecoder(rig, self.name, **opts)
        except ValueError as e:
            raise SourceError(f"{self.name}: {e}") from None
        self.frames = 0

    @classmethod
    def from_uri(cls, uri, **_context):
        _, path = split_target(uri.target)
        o = cls.parse_options(uri.query)
        rig = None
        if "rig" in uri.query or "nodes" in uri.query or not Path(path).is_dir():
            rig = _rig_with_nodes(_load_rig_option(o["rig"])[0], o["nodes"])
        return cls(path, rig, speed=o["speed"], mode=o["mode"], window_ms=o["window_ms"],
                   heartbeat_ms=o["heartbeat_ms"], pdo=int(o["pdo"]) if o["pdo"] else None, name=uri.text)

    def _open(self) -> None:
        if not self.log_path.is_file():
            raise SourceError(f"{self.log_path}: no such CAN log file")
        if not str(self.log_path).lower().endswith(LOG_SUFFIXES):
            raise SourceError(f"{self.log_path}: not a log python-can reads (suffixes {', '.join(LOG_SUFFIXES)})")

    def messages(self):
        import can
        try:
            yield from can.LogReader(str(self.log_path))
        except (ValueError, IndexError, UnicodeDecodeError) as e:
            self._error(f"{self.log_path}: unreadable line after frame {self.frames}: {e}")

    def _run(self, stop: threading.Event) -> None:
        start = time.monotonic_ns()
        t_first = None
        dec = self.decoder
        for msg in self.messages():
            if stop.is_set():
                return
            ts = float(msg.timestamp)
            if t_first is None:
                t_first = ts
                if math.isinf(self.speed):
                    if self.base_ns is not None and self.t_unix0 is not None and abs(ts - self.t_unix0) < 86400:
                        self.origin_ns = self.base_ns + int(round((ts - self.t_unix0) * 1e9))
                    else:
                        self.origin_ns = int(round(ts * 1e9))
                else:
                    self.origin_ns = start
            rel = ts - t_first
            if not math.isinf(self.speed):
                wait = (start + rel / self.speed * 1e9 - time.monotonic_ns()) * 1e-9
                if wait > 0 and stop.wait(wait):
                    return
            host = self.origin_ns + int(round(rel * 1e9 / (1.0 if math.isinf(self.speed) else self.speed)))
            self.frames += 1
            for s in dec.feed(msg, host):
                self._emit(s)

    origin_ns = 0

    def status(self):
        self._device_drops = self.decoder.device_drops
        return super().status()

    def extra_status(self) -> dict:
        d = self.decoder.stats()
        d.update(log=str(self.log_path), frames_read=self.frames, rig=self.rig.name)
        return d


def replay_can_samples(path: str | os.PathLike, rig: Rig | None = None, **opts) -> tuple[list[ToolSample], CanLogSource]:
    """Every sample of a CAN log or session, replayed as fast as possible on the calling thread."""
    src = CanLogSource(str(path), rig, speed=math.inf, **opts)
    src.open()
    out: list[ToolSample] = []
    src.on_sample = out.append
    src._run(threading.Event())
    src.close()
    return out, src
