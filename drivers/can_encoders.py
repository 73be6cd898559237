"""CAN bus encoder rig driver (CANopen, CiA 406) over python-can: encoders → joint vector → tool pose.

    can://virtual/rig0?rig=drill_rail                        (python-can's in-process virtual bus)
    can://socketcan/can0?bitrate=500000&rig=measuring_arm6
    can://slcan//dev/ttyACM0?bitrate=500000                   (Lawicel/SLCAN USB adapters, a pty)
    can://pcan/PCAN_USBBUS1?bitrate=1000000&nodes=1,2,3,4&mode=event&window_ms=2
    can://log/replay_logs/can_drill?speed=max               (a recorded session: drivers.can_log)

Any python-can interface is opened by name: `can://<interface>/<channel>?…`. At start the driver
sends NMT "start remote node" to each of the rig's nodes (and again to a node that reboots). In
`mode=sync` the driver is the SYNC producer at `sync` Hz (`sync=0`: another node produces it).
Every frame received or sent goes through a `CanDecoder` (drivers.can_decoder: grouping, joint
limits, heartbeat watch, faults); this module is the I/O around it.

Faults, all counted in `status().detail` and none fatal: the decoder's, plus bus-off (the bus is
re-opened with back-off), a vanished interface (re-opened with back-off) and failed sends.
Recording (`record_to`) writes every frame received or sent to `can.log` (candump format,
python-can's Logger) in the session directory, beside the manifest stream entry (kind
`can-frames`, with the rig file's text) and a `can.tprec` of connection events; drivers.can_log
replays it.
"""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path

from toolpuppet.core.rig import Rig

from . import canopen as co
from .base import BAUD, LinkDriver, Option, SourceError, number_option, parse_bool
from .can_decoder import CanDecoder
from .can_log import CanLogSource
from .can_log_crc import crc_log_writer
from .can_uri import COMMON_OPTIONS, load_rig_option, rig_with_nodes, split_target

__all__ = ["CanEncoderSource", "interface_error_message"]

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


class CanEncoderSource(LinkDriver):
    """`can://<interface>/<channel>?…` — a live CANopen encoder rig (module docstring)."""

    scheme = "can"
    usage = ("can://<interface>/<channel>?bitrate=N&rig=NAME&nodes=1,2,…&mode=sync|event&sync=HZ"
             " | can://log/<session dir or .log/.asc>?speed=1|max")
    options = {
        **COMMON_OPTIONS,
        "bitrate": Option(number_option(10_000, 1_000_000, integer=True), None, "bit/s (default: the rig file's); not used by virtual"),
        "sync": Option(number_option(0, 10_000), None, "sync mode: produce SYNC at this rate, Hz (0 = another node produces it)"),
        "sync_counter": Option(parse_bool, False, "send the SYNC counter byte (1..240)"),
        "nmt": Option(str, "start", "start: send NMT start to the nodes at open and on boot-up; none: never",
                      ("start", "none")),
        "retry_max": Option(number_option(0, 3600, lo_open=True), 2.0,
                            "longest wait between re-open attempts, seconds"),
        "sleep_after_open": Option(number_option(0, 60), None,
                                   "slcan: seconds to wait after opening the port (default 0; 2 for adapters that "
                                   "reset on open)"),
        "tty_baudrate": Option(BAUD, None, "slcan: serial baud of the adapter"),
        "receive_own_messages": Option(parse_bool, False, "python-can bus option"),
    }

    def __init__(self, interface: str, channel: str, rig: Rig, *, rig_text: str = "", bitrate: int | None = None,
                 mode: str | None = None, sync_hz: float | None = None, sync_counter: bool = False,
                 window_ms: float | None = None, heartbeat_ms: float | None = None, pdo: int | None = None,
                 nmt: str = "start", retry_max: float = 2.0, bus_kwargs: dict | None = None,
                 name: str | None = None) -> None:
        super().__init__(name or f"can://{interface}/{channel}", retry_max)
        self.interface, self.channel, self.rig, self.rig_text = interface, channel, rig, rig_text
        self.bitrate = bitrate or rig.bus.bitrate
        self.decoder = CanDecoder(rig, self.name, mode=mode, window_ms=window_ms, heartbeat_ms=heartbeat_ms, pdo=pdo)
        self.mode = self.decoder.mode
        self.sync_hz = (rig.bus.sync_hz if sync_hz is None else sync_hz) if self.mode == "sync" else 0.0
        self.sync_counter = sync_counter
        self.nmt = nmt
        self.bus_kwargs = dict(bus_kwargs or {})
        self._logger = None
        self.counts = {"sync_sent": 0, "nmt_sent": 0, "send_errors": 0, "bus_restarts": 0, "opens": 0,
                       "open_failures": 0, "vanished": 0, "sync_late": 0, "line_faults": 0}
        self._line_faults_seen = 0
        self._counter = 0

    @classmethod
    def from_uri(cls, uri, **_context):
        interface, channel = split_target(uri.target)
        if interface == "log":
            return CanLogSource.from_uri(uri)
        o = cls.parse_options(uri.query)
        rig, text = load_rig_option(o["rig"])
        rig = rig_with_nodes(rig, o["nodes"])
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

    @property
    def io_process(self) -> bool:
        """python-can's virtual bus lives inside one process; every other interface is a device."""
        return self.interface != "virtual"

    # --- recording ------------------------------------------------------------------------------
    def record_to(self, recorder) -> None:
        """Record every frame (received and sent) to `can.log` (candump format) in the session,
        with `can.log.crc` beside it (a CRC per line: drivers.can_log_crc)."""
        self.recorder = recorder.open_stream(
            "can", "can-frames", uri=self.name, interface=self.interface, channel=self.channel,
            bitrate=self.bitrate, log="can.log", log_format="candump", log_crc="can.log.crc", rig=self.rig.name, rig_toml=self.rig_text,
            nodes=list(self.rig.nodes), mode=self.mode, sync_hz=self.sync_hz,
            window_ms=self.decoder.window * 1e3, heartbeat_ms=self.decoder.heartbeat_s * 1e3, pdo=self.decoder.pdo)
        self._logger = crc_log_writer(Path(recorder.dir) / "can.log")     # + can.log.crc (per-line CRC32)

    def stop_recording(self) -> None:
        self._end_log()
        super().stop_recording()

    def _end_log(self, failed: OSError | None = None) -> None:
        """Close can.log and its sidecar. After a failed write (`failed`, or one at closing: a full
        disk) they end at the last whole line written (drivers.can_log_crc) and the recording
        stops as for any other stream: Recorder.failure says why (forwarded from an I/O process)."""
        lg, self._logger = self._logger, None
        if lg is not None:
            try:
                lg.stop()
            except OSError as e:
                failed = failed or e
            except ValueError:       # closed meanwhile by close()
                pass
        if failed is not None and self.recorder is not None:
            self.recorder.recorder._fail(failed)

    @property
    def log_channel(self) -> str:
        """The interface name in can.log for frames sent and received alike: the channel where it
        is an interface name (can0, vcan0), else e.g. slcan0 (a serial path is no candump name)."""
        if re.fullmatch(r"[A-Za-z][\w.-]{0,14}", self.channel or ""):
            return self.channel
        return f"{self.interface}0"

    def _log(self, msg) -> None:
        lg = self._logger
        if lg is not None:
            msg.channel = self.log_channel
            try:
                lg.on_message_received(msg)
            except OSError as e:
                self._end_log(e)
            except ValueError:       # closed meanwhile by close()
                self._logger = None

    # --- bus ------------------------------------------------------------------------------------
    @property
    def bus(self):
        """The open python-can Bus; None while disconnected."""
        return self._link

    def _make_bus(self):
        import can
        kw = dict(self.bus_kwargs)
        if self.interface != "virtual":
            kw["bitrate"] = self.bitrate
        if self.interface == "slcan":       # python-can's slcan, resyncing on a noisy line (drivers.can_slcan)
            from .can_slcan import ResyncSlcanBus
            kw.setdefault("sleep_after_open", 0.0)
            return ResyncSlcanBus(channel=self.channel, **kw)
        return can.Bus(interface=self.interface, channel=self.channel, **kw)

    def _connect(self) -> None:
        try:
            bus = self._make_bus()
        except Exception as e:  # python-can raises CanError, OSError, ImportError, NameError … by interface
            self.counts["open_failures"] += 1
            raise SourceError(interface_error_message(self.interface, self.channel, e)) from None
        self._attach(bus)
        self._line_faults_seen = 0
        self.counts["opens"] += 1
        self.decoder.reset_groups()
        self._event(f"connected {self.interface}/{self.channel} bitrate={self.bitrate}")
        if self.nmt == "start":
            for n in self.rig.nodes:
                self._send(*co.nmt_frame(co.NMT_START, n))
        self._next_sync = time.time()

    def _close_link(self, bus) -> None:
        try:
            bus.shutdown()
        except Exception:
            pass

    def _drop_link(self, why: str) -> None:
        """Close the bus after a failure; the pose turns invalid until it is re-opened."""
        super()._drop_link(why)
        self.decoder.reset_groups()
        for s in self.decoder._invalid(time.monotonic_ns()):
            self._emit(s)

    def _send(self, cob: int, data: bytes) -> bool:
        """Send one frame; it goes through the decoder and the recording like a received one."""
        import can
        bus = self.bus
        if bus is None:
            return False
        # stamped as it is handed over: an adapter's send returns once the frame left (SLCAN: the
        # serial write drained), when the encoders have long latched on the SYNC
        host_ns = time.monotonic_ns()
        msg = can.Message(arbitration_id=cob, is_extended_id=False, data=data, is_rx=False,
                          channel=self.log_channel, timestamp=time.time())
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
        for s in self.decoder.feed(msg, host_ns):
            self._emit(s)
        return True

    _send_failed = ""

    def _run(self, stop: threading.Event) -> None:
        self._sync_period = 1.0 / self.sync_hz if self.sync_hz > 0 else math.inf
        self._next_sync = time.time()
        self._last_flush = time.monotonic()
        super()._run(stop)

    def _serve(self, bus, stop: threading.Event) -> None:
        """Produce the SYNC when due, then take one frame (or a heartbeat-watch tick)."""
        dec = self.decoder
        now = time.time()
        if now >= self._next_sync:
            if self.sync_counter:
                self._counter = co.next_sync_counter(self._counter)
            self._send(*co.sync_frame(self._counter if self.sync_counter else None))
            self._next_sync += self._sync_period
            if self._next_sync < now:
                self.counts["sync_late"] += 1
                self._next_sync = now + self._sync_period
        timeout = max(0.0, min(self._next_sync - time.time(), 0.02))
        try:
            msg = bus.recv(timeout)
        except Exception as e:  # the interface vanished (unplugged adapter, closed bus, I/O error)
            if not stop.is_set():
                self.counts["vanished"] += 1
                self._drop_link(f"receive failed: {type(e).__name__}: {e}")
            return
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
            self._drop_link(why)
            return
        if dec.bus_off:
            dec.bus_off = False
            self.counts["bus_restarts"] += 1
            self._drop_link("bus-off: re-opening the interface")
            return
        if dec.pending_starts:
            nodes, dec.pending_starts = dec.pending_starts, []
            if self.nmt == "start":
                for n in nodes:
                    self._send(*co.nmt_frame(co.NMT_START, n))
        line_faults = getattr(bus, "faults", 0)
        if line_faults != self._line_faults_seen:     # SLCAN garbage skipped on the line (can_slcan)
            self.counts["line_faults"] += max(0, line_faults - self._line_faults_seen)
            self._line_faults_seen = line_faults
            dec._problem(bus.last_bad_line)
        for text in dec.take_notices():
            self._event(text)
        if self._logger is not None and time.monotonic() - self._last_flush > 0.25:
            self._last_flush = time.monotonic()
            self._flush_log()

    def _flush_log(self) -> None:
        lg = self._logger
        if lg is not None:
            try:
                lg.file.flush()
            except OSError as e:
                self._end_log(e)
            except ValueError:       # closed meanwhile by close()
                self._logger = None

    def _close(self) -> None:
        super()._close()
        self._end_log()

    # --- status ---------------------------------------------------------------------------------
    def status(self):
        self._errors = self.decoder.faults + self._io_errors + self.counts["line_faults"]
        self._device_drops = self.decoder.device_drops
        if self.decoder.problems and self.decoder.problems[-1] != getattr(self, "_shown_problem", None):
            self._shown_problem = self.decoder.problems[-1]
            self._last_error = self._shown_problem
        lost = self.decoder.lost_nodes
        active = [st.active_emcy for st in self.decoder.node.values() if st.active_emcy]
        if lost:
            self._last_error = (f"node{'s' if len(lost) > 1 else ''} {', '.join(map(str, lost))} lost "
                                f"(no heartbeat); pose invalid")
        elif active:
            self._last_error = "; ".join(active) + " (active)"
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

