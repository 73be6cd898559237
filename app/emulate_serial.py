"""Serial IMU emulator: a pseudo-terminal that talks like a WitMotion module or a BNO08x in RVC mode.

    emu = SerialEmulator("witmotion", "hammer")      # factory state: 9600 baud, 10 Hz, no quaternion
    path = emu.start()                                # e.g. /dev/pts/7 (or the stable `link` path)
    ...  serial://{path}?protocol=witmotion&rate=100&setbaud=115200
    emu.unplug(); emu.replug(); emu.close()

`run_serial_emulator(...)` is the blocking form for `toolpuppet emulate serial`.

It writes protocol-true bytes of a core tool motion at the device's rate. The encoder here packs
the bytes itself (struct + its own Euler/checksum code) and shares nothing with the drivers'
parsers, so tests that decode its output cross-check the two.

WitMotion: answers the `FF AA` register protocol — unlock (FF AA 69 88 B5, valid 10 s), RSW 0x02
outputs, RRATE 0x03 rate, BAUD 0x04, save 0x00, read 0x27 (reply: a 0x5F packet). Writes take
effect at once; `replug()` is a power cycle (unsaved settings are lost). The module sends at its own
baud: if the port's baud (the pty's termios speed) differs, the host sees noise and commands are
lost, as on a real UART; the output rate is capped by what the baud carries. BNO08x RVC: banner
lines after power-up, then 19-byte frames at 100 Hz; yaw relative to the heading at reset.

The IMU's orientation is derived from the tool pose as q_imu = q_heading⁻¹ ⊗ q_tool ⊗ q_mount,
the inverse of the driver's pivot model (identity mount, zero heading by default).
"""

from __future__ import annotations

import math
import os
import select
import struct
import sys
import termios
import threading
import time
import tty
from collections import deque

import numpy as np

from toolpuppet.app.pty_link import point_link, remove_link
from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import quat_conj, quat_from_axis_angle, quat_mul, quat_normalize, quat_to_matrix

PROTOCOLS = ("witmotion", "bno08x-rvc")
_BAUDS = (2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
_SPEED_OF = {getattr(termios, f"B{b}"): b for b in _BAUDS if hasattr(termios, f"B{b}")}
_WIT_RATES = {0x01: 0.2, 0x02: 0.5, 0x03: 1, 0x04: 2, 0x05: 5, 0x06: 10, 0x07: 20, 0x08: 50, 0x09: 100,
              0x0A: 125, 0x0B: 200}
_WIT_BAUDS = {0x01: 4800, 0x02: 9600, 0x03: 19200, 0x04: 38400, 0x05: 57600, 0x06: 115200, 0x07: 230400,
              0x08: 460800, 0x09: 921600}
_WIT_FACTORY = {0x02: 0x001E, 0x03: 0x06, 0x04: 0x02}
CHIP_EPOCH = (24, 3, 1)       # the emulated RTC reads 2024-03-01 00:00:00.000 at motion time 0
BNO_BANNER = b"%Hillcrest Labs 10003608\r\n%SW Ver 3.2.13 (emulated)\r\n%RVC mode\r\n"


def find_motion(name: str):
    """A core motion by its name or its tool's name (`hammer` → hammer_strikes)."""
    try:
        return motion(name)
    except KeyError as e:
        raise ValueError(e.args[0]) from None


def _euler_zyx_deg(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) degrees with R = Rz(yaw)·Ry(pitch)·Rx(roll), written out independently."""
    x, y, z, w = (float(v) for v in q)
    sinp = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, sinp)))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def wit_packet(kind: int, payload: bytes) -> bytes:
    head = bytes([0x55, kind]) + payload
    return head + bytes([sum(head) & 0xFF])


def wit_words(kind: int, a: float, b: float, c: float, d: float) -> bytes:
    return wit_packet(kind, struct.pack("<hhhh", _i16(a), _i16(b), _i16(c), _i16(d)))


def bno_frame(index: int, yaw_deg: float, pitch_deg: float, roll_deg: float, accel_mg) -> bytes:
    body = struct.pack("<Bhhhhhh", index & 0xFF, _i16(yaw_deg * 100), _i16(pitch_deg * 100), _i16(roll_deg * 100),
                       *(_i16(a) for a in accel_mg)) + b"\x00\x00\x00"
    return b"\xaa\xaa" + body + bytes([sum(body) & 0xFF])


class SerialEmulator:
    """A pty speaking `protocol` with the motion `motion`; see the module docstring."""

    def __init__(self, protocol: str, motion: str = "hammer", rate: float | None = None, noise: float = 0.0,
                 dropouts: float = 0.0, garbage: float = 0.0, *, corrupt: float = 0.0, baud: int | None = None,
                 seed: int = 0, link: str | None = None, heading_deg: float = 0.0, mount_quat=None,
                 state: dict | None = None) -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, not {protocol!r}")
        self.protocol = protocol
        self.motion = find_motion(motion)
        self.noise_deg = float(noise)
        self.dropouts = float(dropouts)
        self.garbage = float(garbage)
        self.corrupt = float(corrupt)
        self.link = link
        self.rng = np.random.default_rng(seed)
        self.q_heading = quat_from_axis_angle(np.array([0, 0, 1.0]), math.radians(heading_deg))
        self.q_mount = np.array([0, 0, 0, 1.0]) if mount_quat is None else quat_normalize(mount_quat)
        # Non-volatile registers (what `save` keeps) and the live ones.
        if protocol == "witmotion":
            nv = dict(_WIT_FACTORY)
            if baud is not None:
                nv[0x04] = {v: k for k, v in _WIT_BAUDS.items()}[baud]
            if rate is not None:
                nv[0x03] = {float(v): k for k, v in _WIT_RATES.items()}[float(rate)]
            nv.update(state or {})
        else:
            nv = {}
        self.saved = nv
        self.regs = dict(nv)
        self.bno_rate = 100.0 if rate is None else float(rate)
        self.bno_baud = 115200 if baud is None else baud
        self.truth: deque = deque(maxlen=20000)   # (host_ns, key, tool quat xyzw, motion t)
        self.commands: list[bytes] = []           # FF AA commands understood
        self.bytes_out = 0
        self.groups_out = 0
        self._master = self._slave = None
        self._path: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._plug = threading.Lock()
        self._t0 = self._due = time.monotonic()
        self._k = 0
        self._unlocked_until = 0.0
        self._rx = bytearray()
        self._q_prev = None

    # --- device state ---------------------------------------------------------------------------
    @property
    def baud(self) -> int:
        return _WIT_BAUDS.get(self.regs.get(0x04), 9600) if self.protocol == "witmotion" else self.bno_baud

    @property
    def outputs(self) -> int:
        return self.regs.get(0x02, 0x001E)

    @property
    def rate(self) -> float:
        if self.protocol != "witmotion":
            return self.bno_rate
        want = _WIT_RATES.get(self.regs.get(0x03, 0x06), 0.0)
        kinds = bin(self.outputs & 0x07FF).count("1")
        cap = self.baud / 10.0 / max(1, 11 * kinds)   # the module lowers its rate to fit the link
        return min(want, cap)

    @property
    def path(self) -> str | None:
        return self.link or self._path

    # --- plugging -------------------------------------------------------------------------------
    def _plug_in(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        speed = getattr(termios, f"B{self.baud}", termios.B9600)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._path = os.ttyname(slave)
        if self.link:
            point_link(self.link, self._path)
        self._power_on()

    def _power_on(self) -> None:
        self.regs = dict(self.saved)
        self._k = 0
        self._t0 = self._due = time.monotonic()
        self._q_prev = None
        self._rx.clear()
        if self.protocol == "bno08x-rvc":
            self._write(BNO_BANNER)

    def start(self) -> str:
        """Plug in and start sending; returns the path the host should open."""
        if self._thread is not None:
            return self.path
        self._plug_in()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="toolpuppet-emulator", daemon=True)
        self._thread.start()
        return self.path

    def unplug(self) -> None:
        """Close the pty (the host sees the device vanish); the stable link is removed too."""
        with self._plug:
            remove_link(self.link)
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None

    def replug(self) -> str:
        """A new pty (a power cycle: unsaved settings are lost); returns the path."""
        with self._plug:
            if self._master is None:
                self._plug_in()
        return self.path

    def reset(self) -> None:
        """Reset the chip while plugged in (BNO08x: banner again, index from 0; WitMotion: reload saved)."""
        with self._plug:
            self._power_on()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        self.unplug()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    # --- I/O --------------------------------------------------------------------------------------
    def _host_baud(self) -> int | None:
        try:
            return _SPEED_OF.get(termios.tcgetattr(self._slave)[5])
        except (termios.error, TypeError, OSError):
            return None

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return
        if self._host_baud() != self.baud:
            # Wrong baud at the host: it sees framing noise, never our packets.
            data = bytes(self.rng.integers(0, 256, len(data), dtype=np.uint8))
        try:
            self.bytes_out += os.write(self._master, data)
        except (BlockingIOError, OSError):
            pass   # the host is not reading: a real UART overruns too

    def _read_commands(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return
        if self._host_baud() != self.baud:
            return     # sent at the wrong baud: garbled, ignored
        self._rx += data
        while True:
            i = self._rx.find(b"\xff\xaa")
            if i < 0:
                del self._rx[:max(0, len(self._rx) - 1)]
                return
            if len(self._rx) - i < 5:
                del self._rx[:i]
                return
            cmd = bytes(self._rx[i:i + 5])
            del self._rx[:i + 5]
            self._command(cmd)

    def _command(self, cmd: bytes) -> None:
        reg, value = cmd[2], cmd[3] | (cmd[4] << 8)
        now = time.monotonic()
        if self.protocol != "witmotion":
            return     # RVC mode is transmit-only
        if reg == 0x69 and value == 0xB588:
            self._unlocked_until = now + 10.0
            self.commands.append(cmd)
            return
        if reg == 0x27:
            first = value & 0xFF
            words = [self.regs.get(first + k, 0) for k in range(4)]
            self._write(wit_packet(0x5F, struct.pack("<HHHH", *words)))
            self.commands.append(cmd)
            return
        if now > self._unlocked_until:
            return     # locked: the module ignores writes
        self._unlocked_until = now + 10.0
        self.commands.append(cmd)
        if reg == 0x00:
            self.saved = dict(self.regs)
        elif reg == 0x03 and value in _WIT_RATES:
            self.regs[0x03] = value
            self._due = now
        elif reg == 0x04 and value in _WIT_BAUDS:
            self.regs[0x04] = value      # from now on the module talks at the new baud
        elif reg == 0x02:
            self.regs[0x02] = value
        else:
            self.regs[reg] = value

    # --- encoding -------------------------------------------------------------------------------
    def _imu_quat(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        _, q_tool = self.motion(t)
        q_tool = q_tool[0]
        q = quat_mul(quat_conj(self.q_heading), quat_mul(q_tool, self.q_mount))
        if self.noise_deg > 0:
            rv = self.rng.normal(0.0, math.radians(self.noise_deg), 3)
            ang = float(np.linalg.norm(rv))
            if ang > 0:
                q = quat_mul(q, quat_from_axis_angle(rv / ang, ang))
        return q_tool, q / np.linalg.norm(q)

    def _wit_group(self, t: float, host_ns: int) -> bytes:
        q_tool, q = self._imu_quat(t)
        on = self.outputs
        out = []
        ms_total = int(round(t * 1000.0))
        yy, mo, dd = CHIP_EPOCH
        days, rem = divmod(ms_total, 86_400_000)
        hh, rem = divmod(rem, 3_600_000)
        mi, rem = divmod(rem, 60_000)
        ss, ms = divmod(rem, 1000)
        key = float((((dd + days) * 24 + hh) * 60 + mi) * 60 + ss) + ms / 1000.0
        r = quat_to_matrix(q)
        if on & 0x001:
            out.append(wit_packet(0x50, struct.pack("<BBBBBBH", yy, mo, dd + days, hh, mi, ss, ms)))
        if on & 0x002:
            g = r.T @ np.array([0.0, 0.0, 1.0])          # gravity in the sensor frame, g
            out.append(wit_words(0x51, *(g * 32768 / 16), 2500))
        if on & 0x004:
            if self._q_prev is None:
                w = np.zeros(3)
            else:
                dq = quat_mul(quat_conj(self._q_prev), q)
                dq = dq if dq[3] >= 0 else -dq
                w = np.degrees(2.0 * dq[:3] * self.rate)
            out.append(wit_words(0x52, *(w * 32768 / 2000), 0))
        if on & 0x008:
            roll, pitch, yaw = _euler_zyx_deg(q)
            out.append(wit_words(0x53, roll * 32768 / 180, pitch * 32768 / 180, yaw * 32768 / 180, 0x1234))
        if on & 0x010:
            m = r.T @ np.array([300.0, 0.0, -400.0])
            out.append(wit_words(0x54, *m, 2500))
        if on & 0x200:
            qq = q if q[3] >= 0 else -q
            out.append(wit_words(0x59, qq[3] * 32768, qq[0] * 32768, qq[1] * 32768, qq[2] * 32768))
        self._q_prev = q
        self.truth.append((host_ns, key, q_tool, t))
        return b"".join(out)

    def _bno_frame(self, k: int, t: float, host_ns: int) -> bytes:
        q_tool, q = self._imu_quat(t)
        roll, pitch, yaw = _euler_zyx_deg(q)
        g = quat_to_matrix(q).T @ np.array([0.0, 0.0, 1000.0])
        self.truth.append((host_ns, k & 0xFF, q_tool, t))
        return bno_frame(k, yaw, pitch, roll, g)

    def _tick(self) -> None:
        k = self._k
        rate = self.rate
        t = self._due - self._t0
        t = round(t, 3) if self.protocol == "witmotion" else t
        now = time.monotonic()
        self._due = now if now - self._due > 0.5 else self._due + 1.0 / rate
        host_ns = time.monotonic_ns()
        data = self._wit_group(t, host_ns) if self.protocol == "witmotion" else self._bno_frame(k, t, host_ns)
        self._k += 1
        if self.dropouts and self.rng.random() < self.dropouts:
            self.truth.pop()
            return
        if self.corrupt and self.rng.random() < self.corrupt and data:
            b = bytearray(data)
            j = int(self.rng.integers(2, len(b)))
            b[j] ^= 1 << int(self.rng.integers(0, 8))
            data = bytes(b)
            self.truth.pop()
        if self.garbage and self.rng.random() < self.garbage:
            junk = self.rng.integers(0, 256, int(self.rng.integers(1, 40)), dtype=np.uint8)
            junk[(junk == 0x55) | (junk == 0xAA)] = 0x00
            data = bytes(junk) + data
        self._write(data)
        self.groups_out += 1

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._plug:
                master = self._master
                if master is None:
                    wait = 0.01
                else:
                    wait = (self._due if self.rate > 0 else math.inf) - time.monotonic()
                    if wait <= 0:
                        self._tick()
                        continue
            if master is None:
                self._stop.wait(wait)
                continue
            try:
                ready, _, _ = select.select([master], [], [], min(wait, 0.05))
            except (OSError, ValueError):
                continue
            if ready:
                with self._plug:
                    if self._master is not None:
                        self._read_commands()


def run_serial_emulator(protocol: str, motion: str = "hammer", rate: float | None = None, noise: float = 0.0,
                        dropouts: float = 0.0, garbage: float = 0.0, *, corrupt: float = 0.0,
                        baud: int | None = None, seconds: float | None = None, link: str | None = None,
                        seed: int = 0, out=print) -> int:
    """Run an emulator until Ctrl-C (or `seconds`); prints the path to open. Returns an exit code.

    CLI: ``toolpuppet emulate serial --protocol witmotion|bno08x-rvc --motion hammer [--rate HZ]
    [--noise DEG] [--dropouts P] [--garbage P] [--corrupt P] [--baud N] [--seconds S] [--link PATH]``.
    """
    emu = SerialEmulator(protocol, motion, rate, noise, dropouts, garbage, corrupt=corrupt, baud=baud,
                         seed=seed, link=link)
    path = emu.start()
    hint = "&rate=100&setbaud=115200" if protocol == "witmotion" else ""
    out(f"emulating {protocol} ({emu.motion.name}) at {emu.baud} baud, {emu.rate:g} Hz on {path}")
    out(f"  try: toolpuppet live --source 'serial://{path}?protocol={protocol}{hint}' --tool {emu.motion.tool}")
    try:
        end = math.inf if seconds is None else time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(min(0.2, max(0.0, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    out(f"emulator closed after {emu.groups_out} packets, {emu.bytes_out} bytes")
    return 0


if __name__ == "__main__":   # python -m toolpuppet.app.emulate_serial witmotion hammer
    sys.exit(run_serial_emulator(sys.argv[1] if len(sys.argv) > 1 else "witmotion",
                                 sys.argv[2] if len(sys.argv) > 2 else "hammer"))
