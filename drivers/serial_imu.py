"""Serial IMU driver (pyserial): WitMotion WIT protocol and BNO08x UART-RVC, with reconnect.

    serial:///dev/ttyUSB0?protocol=witmotion                  (baud probed; 9600 factory default)
    serial:///dev/ttyUSB0?protocol=witmotion&baud=9600&rate=100&setbaud=115200
                                                              (configure a factory-fresh module)
    serial:///dev/ttyUSB0?protocol=bno08x-rvc                 (115200, 100 Hz fixed)
    serial://COM5?protocol=witmotion&baud=115200&tool=hammer&mount=0,0,90

The transport (open, read; reconnect with back-off from base.LinkDriver) is `SerialImuSource`;
decoding is a `SerialDecoder` (drivers/serial_decoder.py: parser → IMU orientation → pivot model →
ToolSample), the same object the replay source uses, so a recorded session replays through exactly
the code a live one ran. Here too: the port helpers, WitMotion configuration and `toolpuppet
setup-imu`.
"""

from __future__ import annotations

import errno as _errno
import math
import threading
import time

from . import witmotion as wit
from .base import BAUD, LinkDriver, Option, SourceError, number_option, parse_bool
from .pivot import PivotModel, pivot_for_tool
from .serial_decoder import make_decoder
from .serial_probe import PROBE_BAUDS, PROTOCOLS, LinkHint, probe_baud

DEFAULT_BAUD = {"witmotion": "auto", "bno08x-rvc": 115200}


# --- port helpers --------------------------------------------------------------------------------
def list_serial_ports() -> list[str]:
    """'device (description)' for each serial port pyserial finds."""
    try:
        from serial.tools import list_ports
        return [f"{p.device} ({p.description})" if p.description and p.description != "n/a" else p.device
                for p in sorted(list_ports.comports(), key=lambda p: p.device)]
    except Exception:  # listing is best effort
        return []


def port_error_message(port: str, exc: BaseException) -> str:
    """A message that says what failed, which ports exist and what to check."""
    err = getattr(exc, "errno", None)
    text = str(exc)
    ports = list_serial_ports()
    lines = [f"cannot open serial port {port!r}: {text}"]
    lines.append("serial ports present: " + (", ".join(ports) if ports else "none found"))
    if err == _errno.EACCES or "ermission" in text:
        lines.append("check: your user may open the port — on Linux join the 'dialout' group "
                     "(sudo usermod -aG dialout $USER, then log out and in) or fix the device's permissions")
    elif err == _errno.EBUSY or "busy" in text.lower() or "multiple access" in text:
        lines.append("check: no other program (a serial monitor, ModemManager, another toolpuppet) holds the port")
    else:
        lines.append("check: the device is plugged in and the name is right (Linux /dev/ttyUSB0 or /dev/ttyACM0, "
                     "macOS /dev/cu.usbserial-…, Windows COM3); permissions — on Linux the 'dialout' group")
    return "\n  ".join(lines)


def open_port(port: str, baud: int, timeout: float = 0.05):
    import serial
    try:
        return serial.Serial(port, baudrate=baud, timeout=timeout, write_timeout=1.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as e:
        raise SourceError(port_error_message(port, e)) from None


def _read_registers(ser, first: int, timeout: float = 1.0) -> tuple | None:
    """Ask the module for registers first…first+3 and wait for its 0x5F reply."""
    parser = wit.WitMotionParser()
    ser.write(wit.read_command(first))
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for p in parser.feed(ser.read(max(1, ser.in_waiting))):
            if p.type == wit.REGISTERS:
                return p.values
    return None


def configure_witmotion(ser, *, rate_hz: float | None = None, outputs=None, baud: int | None = None,
                        save: bool = True, verify: bool = True, gap_s: float = 0.05, tx_log=None) -> dict:
    """Configure a WitMotion module over an open pyserial port with FF AA register writes.

    Sends unlock, output content (RSW), output rate (RRATE), save, then the baud (BAUD) last;
    after a baud change the port follows to the new baud and unlock + save are sent again there.
    With `verify`, reads RSW/RRATE/BAUD back (0x5F reply) and reports them. `tx_log(bytes)` sees
    every command written (the recorder keeps them). Returns a report dict; raises SourceError if
    the module never answers the read-back.
    """
    def send(cmd: bytes) -> None:
        ser.write(cmd)
        ser.flush()
        if tx_log is not None:
            tx_log(cmd)
        time.sleep(gap_s)

    for cmd in wit.config_commands(rate_hz=rate_hz, outputs=outputs, baud=baud, save=save):
        send(cmd)
    if baud is not None and baud != ser.baudrate:
        ser.baudrate = baud
        time.sleep(gap_s)
        if save:
            send(wit.UNLOCK)
            send(wit.SAVE)
    report = {"baud": ser.baudrate, "rate_hz": rate_hz, "outputs": list(outputs) if outputs else None,
              "saved": save, "verified": False}
    if verify:
        ser.reset_input_buffer()
        regs = _read_registers(ser, wit.REG_RSW)
        if regs is None:
            raise SourceError(f"the WitMotion module on {ser.port} did not answer a register read at {ser.baudrate} "
                              "baud; check the baud rate (try baud=auto) and the TX wire (host → module RX)")
        rsw, rrate, bcode = regs[0], regs[1], regs[2]
        report.update(rsw=rsw, rate_code=rrate, baud_code=bcode)
        ok = True
        if outputs is not None:
            ok &= rsw == wit.outputs_value(outputs)
        if rate_hz is not None:
            ok &= rrate == wit.rate_code(rate_hz)
        if baud is not None:
            ok &= bcode == wit.baud_code(baud)
        report["verified"] = bool(ok)
    return report


def _float_list(n):
    def parse(text: str):
        v = [float(x) for x in text.split(",")]
        if len(v) != n or not all(math.isfinite(x) for x in v):
            raise ValueError(f"needs {n} comma-separated numbers")
        return v
    return parse


def _baud(text: str):
    return "auto" if text == "auto" else BAUD(text)


class SerialImuSource(LinkDriver):
    scheme = "serial"
    io_process = True
    usage = "serial://<device>?protocol=witmotion|bno08x-rvc&baud=N|auto&rate=HZ&setbaud=N&tool=NAME"
    options = {
        "protocol": Option(str, None, "witmotion or bno08x-rvc", PROTOCOLS),
        "baud": Option(_baud, None, "port baud, or auto to probe (witmotion default auto, bno08x-rvc 115200)"),
        "rate": Option(number_option(0, 1000, lo_open=True), None,
                       "witmotion: set the output rate (Hz) on connect (FF AA writes)"),
        "setbaud": Option(BAUD, None, "witmotion: switch the module to this baud on connect"),
        "outputs": Option(lambda s: tuple(s.split(",")), None,
                          "witmotion: outputs to enable when configuring (default time,accel,gyro,angle,quat)"),
        "save": Option(parse_bool, True, "witmotion: save the configuration in the module (1/0)"),
        "orientation": Option(str, "auto", "witmotion: orientation from quat, angle or auto", ("auto", "quat", "angle")),
        "tool": Option(str, None, "tool kind for the pivot defaults: hammer, drill, rag, bat, broom, spade, generic "
                                  "(default: the app's --tool profile)"),
        "mount": Option(_float_list(3), None, "IMU mounting rotation in the tool frame, roll,pitch,yaw degrees"),
        "heading": Option(number_option(-360, 360), None, "yaw of the IMU's reference frame in the world, degrees"),
        "pivot": Option(_float_list(3), None, "world point the tool swings about, x,y,z metres"),
        "retry_max": Option(number_option(0, 3600, lo_open=True), 2.0, "longest wait between reconnect attempts, seconds"),
    }

    def __init__(self, port: str, protocol: str, *, baud="default", pivot: PivotModel | None = None,
                 rate_hz: float | None = None, setbaud: int | None = None, outputs=None, save: bool = True,
                 orientation: str = "auto", retry_max: float = 2.0, name: str | None = None) -> None:
        if protocol not in PROTOCOLS:
            raise SourceError(f"serial:// needs protocol= one of {', '.join(PROTOCOLS)}, not {protocol!r}")
        if protocol != "witmotion" and (rate_hz is not None or setbaud is not None or outputs is not None):
            raise SourceError(f"{protocol} has no configuration commands (rate, setbaud, outputs are for witmotion); "
                              "the BNO08x in RVC mode always sends 100 Hz at 115200 baud")
        super().__init__(name or f"serial://{port}?protocol={protocol}", retry_max)
        self.port = port
        self.protocol = protocol
        self.baud_option = DEFAULT_BAUD[protocol] if baud in ("default", None) else baud
        self.baud = 9600 if self.baud_option == "auto" else int(self.baud_option)
        if rate_hz is not None:
            wit.rate_code(rate_hz)
        if setbaud is not None:
            wit.baud_code(setbaud)
        if rate_hz is not None or setbaud is not None:
            outputs = tuple(outputs) if outputs else wit.TRACKING_OUTPUTS
        if outputs is not None:
            wit.outputs_value(outputs)
        self.rate_hz, self.setbaud, self.outputs, self.save = rate_hz, setbaud, outputs, save
        self.decoder = make_decoder(protocol, pivot, self.name, orientation=orientation)
        self.config_report: dict | None = None
        self.hint = LinkHint(port, protocol, self.baud)

    @classmethod
    def from_uri(cls, uri, *, profile=None, **_ignored) -> "SerialImuSource":
        """`profile`: the app's ToolProfile (its kind picks the pivot defaults)."""
        o = cls.parse_options(uri.query)
        if not uri.target:
            raise SourceError("serial:// needs a device, e.g. serial:///dev/ttyUSB0?protocol=witmotion; "
                              "ports present: " + (", ".join(list_serial_ports()) or "none found"))
        if o["protocol"] is None:
            raise SourceError(f"serial:// needs protocol=, one of {', '.join(PROTOCOLS)}")
        try:
            pivot = pivot_for_tool(o["tool"] or profile, pivot_world=o["pivot"], heading_deg=o["heading"],
                                   mount_rpy_deg=o["mount"])
        except (ValueError, KeyError) as e:
            raise SourceError(f"serial:// pivot model: {e}") from None
        try:
            return cls(uri.target, o["protocol"], baud=o["baud"], pivot=pivot, rate_hz=o["rate"],
                       setbaud=o["setbaud"], outputs=o["outputs"], save=o["save"],
                       orientation=o["orientation"], retry_max=o["retry_max"], name=uri.text)
        except ValueError as e:
            raise SourceError(f"serial://: {e}") from None

    def record_to(self, recorder) -> None:
        """Record the raw bytes as received (plus TX commands and connect events)."""
        self.recorder = recorder.open_stream(
            "serial", "serial-bytes", uri=self.name, port=self.port, protocol=self.protocol, baud=self.baud,
            orientation=self.decoder.orientation if self.protocol == "witmotion" else "auto",
            pivot=self.decoder.pivot.as_dict())

    # --- connection -----------------------------------------------------------------------------
    def _connect(self) -> None:
        """Open the port, find the baud, configure the module if asked. Raises SourceError."""
        ser = open_port(self.port, self.baud)
        try:
            if self.baud_option == "auto":
                order = (self.baud,) + tuple(b for b in PROBE_BAUDS if b != self.baud)
                found = probe_baud(ser, self.protocol, order)
                if found is None:
                    raise SourceError(f"no {self.protocol} packets on {self.port} at any baud "
                                      f"({', '.join(map(str, PROBE_BAUDS))}); check the wiring (module TX → "
                                      "adapter RX), power, and that it is a WitMotion module")
                self.baud = found
            if self.protocol == "witmotion" and (self.rate_hz is not None or self.setbaud is not None):
                rec = self.recorder
                self.config_report = configure_witmotion(
                    ser, rate_hz=self.rate_hz, outputs=self.outputs, baud=self.setbaud, save=self.save,
                    tx_log=(lambda b: rec.tx(b, time.monotonic_ns())) if rec is not None else None)
                self.baud = ser.baudrate
                if not self.config_report["verified"]:
                    self._error(f"WitMotion configuration read back differs: {self.config_report}")
                ser.reset_input_buffer()
        except BaseException:
            ser.close()
            raise
        self.decoder.reset()
        self.hint.restart(time.monotonic(), self.baud)
        self._attach(ser)
        self._event(f"connected {self.port} baud={self.baud}")

    def _serve(self, ser, stop: threading.Event) -> None:
        import serial
        try:
            data = ser.read(max(1, ser.in_waiting))
        except (serial.SerialException, OSError, TypeError, AttributeError) as e:
            if not stop.is_set():
                self._drop_link(f"read failed: {e}")
            return
        n = 0
        if data:
            host_ns = time.monotonic_ns()
            rec = self.recorder
            if rec is not None:
                rec.chunk(data, host_ns)
            for s in self.decoder.feed(data, host_ns):
                self._emit(s)
                n += 1
            self._errors = self.decoder.checksum_errors + self.decoder.rejected + self._io_errors
        if self.hint.feed(data, n, time.monotonic()) and self.hint.text:
            self._last_error = self.hint.text      # the status line and the HUD show it

    def _close_link(self, ser) -> None:
        ser.close()

    def _error(self, text: str) -> None:
        """Every problem this driver reports is an I/O one; status() adds the decoder's counters."""
        self._io_error(text)

    def status(self):
        self._device_drops = self.decoder.device_drops
        self._errors = self.decoder.checksum_errors + self.decoder.rejected + self._io_errors
        return super().status()

    def extra_status(self) -> dict:
        d = self.decoder.stats()
        d.update(port=self.port, baud=self.baud)
        if self.hint.text:
            d["hint"] = self.hint.text
        if self.config_report:
            d["config"] = self.config_report
        return d


def setup_imu(port: str, protocol: str = "witmotion", *, baud: int | str = "auto", rate: float = 100.0,
              new_baud: int | None = 115200, outputs=None, save: bool = True, out=print) -> int:
    """`toolpuppet setup-imu`: put a (factory-fresh) IMU into its tracking configuration.

    WitMotion: find the module's baud (or use `baud`), then unlock, enable `outputs` (default
    time, accel, gyro, angle, quaternion), set `rate` Hz, save, switch to `new_baud`, save again and
    read the registers back. BNO08x RVC has nothing to configure: report what arrives.
    Returns a process exit code (0 ok, 1 failed, 2 cannot open the port).
    """
    if protocol not in PROTOCOLS:
        out(f"unknown protocol {protocol!r}; protocols are {', '.join(PROTOCOLS)}")
        return 2
    import serial
    try:
        ser = open_port(port, 115200 if baud == "auto" else int(baud))
    except SourceError as e:
        out(str(e))
        return 2
    try:
        return _setup(ser, port, protocol, baud, rate, new_baud, outputs, save, out)
    except (serial.SerialException, OSError) as e:
        out(f"{port}: the port failed during setup ({e}); was the device unplugged?")
        return 2
    finally:
        ser.close()


def _setup(ser, port, protocol, baud, rate, new_baud, outputs, save, out) -> int:
    if baud == "auto":
        found = probe_baud(ser, protocol)
        if found is None:
            out(f"no {protocol} data on {port} at any baud ({', '.join(map(str, PROBE_BAUDS))}); "
                "check power, wiring (module TX → adapter RX) and the protocol")
            return 1
        out(f"{port}: {protocol} found at {found} baud")
    if protocol == "bno08x-rvc":
        out("BNO08x in UART-RVC mode is transmit-only (115200 baud, 100 Hz fixed): nothing to configure. "
            "If nothing arrives, check PS0 high / PS1 low (Adafruit breakout: P0 jumper) and reset the chip.")
        return 0
    outs = tuple(outputs) if outputs else wit.TRACKING_OUTPUTS
    if new_baud is not None and rate > wit.max_rate_for_baud(new_baud, outs):
        out(f"{rate:g} Hz of {', '.join(outs)} does not fit {new_baud} baud "
            f"(max {wit.max_rate_for_baud(new_baud, outs):.0f} Hz); choose a higher baud")
        return 1
    try:
        wit.rate_code(rate)
        report = configure_witmotion(ser, rate_hz=rate, outputs=outs, baud=new_baud, save=save)
    except (SourceError, ValueError) as e:
        out(str(e))
        return 1
    out(f"{port}: outputs {', '.join(outs)}, {rate:g} Hz, {report['baud']} baud"
        f"{', saved' if save else ' (not saved: lost at power-off)'}; read back "
        f"{'matches' if report['verified'] else 'DIFFERS: ' + str(report)}")
    out(f"use: --source 'serial://{port}?protocol=witmotion&baud={report['baud']}'")
    return 0 if report["verified"] else 1
