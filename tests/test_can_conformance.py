"""CAN path conformance: logs written here by an independent writer (not app/emulate_can.py),
replayed through drivers.can_log + drivers.can_decoder.

Formats written by hand from the format descriptions:
  candump -l   `(1699999999.123456) can0 181#0A0B0C0D`, optional trailing ` R`/` T` (direction,
               as python-can and newer can-utils write it), remote `181#R` / `181#R4`, CAN FD
               `181##<flags><data>`, extended ids as 8 hex digits, error frames with CAN_ERR_FLAG
               (0x20000000) set in the 8-digit id and the error class bits below it
               (linux/can/error.h; 8 data bytes).
  Vector ASC   header `date …`, `base hex  timestamps absolute`, `internal events logged`,
               `// comments`, `Begin Triggerblock …`, lines `<t> <ch> <id>[x] Rx|Tx d <dlc> <bytes>`,
               `<t> <ch> ErrorFrame`.
Rig: calibration/rigs/drill_rail.toml (nodes 1..4: lift, traverse, feed, swivel). Expected joint
values are computed here from the file's numbers (zero, direction, resolution, range), not with
core.rig's conversion.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.core.rig import rig_fk
from toolpuppet.drivers.can_log import replay_can_samples
from toolpuppet.drivers.rigs import rig_from_text

RIG_FILE = Path(__file__).resolve().parents[1] / "calibration" / "rigs" / "drill_rail.toml"
RIG_TEXT = RIG_FILE.read_text()
T0 = 1699999999.0

# drill_rail numbers, copied from the rig file: (zero, direction, counts per unit, range)
ENC = {1: (1000000, 1, 1e6, 1 << 32), 2: (2000000, -1, 1e6, 1 << 32), 3: (500000, 1, 1e6, 1 << 32),
       4: (100, 1, 16384 / (2 * math.pi), 16384)}


def counts_for(node, q, enc=ENC):
    zero, d, k, rng = enc[node]
    return (zero + d * int(round(q * k))) % rng


def joint_of(node, counts, enc=ENC):
    zero, d, k, rng = enc[node]
    x = (counts - zero) % rng
    if x >= rng // 2:
        x -= rng
    return d * x / k


def rig(text=RIG_TEXT):
    return rig_from_text(text, "drill_rail (test)")


# --- independent writers --------------------------------------------------------------------------
def candump(ts, cob, data=b"", *, ext=False, rtr=None, fd_flags=None, err=False, iface="can0", extra=""):
    if err:
        ident = f"{0x20000000 | cob:08X}"
    elif ext:
        ident = f"{cob:08X}"
    else:
        ident = f"{cob:03X}"
    if rtr is not None:
        body = "R" + (str(rtr) if rtr else "")
    elif fd_flags is not None:
        body = f"#{fd_flags:X}{data.hex().upper()}"
    else:
        body = data.hex().upper()
    return f"({ts:.6f}) {iface} {ident}#{body}{extra}"


def asc_line(rel, cob, data=b"", *, ch=1, ext=False, tx=False):
    ident = f"{cob:X}x" if ext else f"{cob:X}"
    return f"{rel:11.6f} {ch}  {ident:<15} {'Tx' if tx else 'Rx'}   d {len(data)} {' '.join(f'{b:02X}' for b in data)}"


ASC_HEADER = ("date Mon Nov 14 03:33:19.123 pm 2023\n"
              "base hex  timestamps absolute\n"
              "internal events logged\n"
              "// version 9.0.0\n"
              "Begin Triggerblock Mon Nov 14 03:33:19.123 pm 2023\n"
              "   0.000000 Start of measurement\n")


def pdo(node, counts, extra=b""):
    return 0x180 + node, (counts & 0xFFFFFFFF).to_bytes(4, "little") + extra


class Bus:
    """A scripted CANopen session: SYNC at 100 Hz, every operational node answers with TPDO1,
    heartbeats at 100 ms. Frames are (t, cob, data); `poses` keeps the joint values per SYNC."""

    def __init__(self, nodes=(1, 2, 3, 4), enc=ENC):
        self.frames = []
        self.enc = enc
        self.state = {n: None for n in nodes}
        self.poses = {}          # SYNC time → joint vector answered by every node
        self.extra = {}

    def hb(self, t, node, state):
        self.frames.append((t, 0x700 + node, bytes((state,))))
        self.state[node] = state

    def run(self, t0, n_sync, q_of, hb_nodes=None, silent=()):
        for k in range(n_sync):
            t = t0 + k * 0.01
            self.frames.append((t, 0x080, b""))
            q = q_of(k)
            answered = []
            for i, n in enumerate(sorted(self.state)):
                if n in silent or self.state[n] != 0x05:
                    continue
                cob, data = pdo(n, counts_for(n, q[i], self.enc), self.extra.get(n, b""))
                self.frames.append((t + 0.0002 * (i + 1), cob, data))
                answered.append(n)
            if len(answered) == len(self.state):
                self.poses[round(t, 6)] = q
            if k % 10 == 0:
                for n in sorted(self.state):
                    if n not in silent and self.state[n] is not None and (hb_nodes is None or n in hb_nodes):
                        self.frames.append((t + 0.003, 0x700 + n, bytes((self.state[n],))))
        return t0 + n_sync * 0.01

    def candump(self, **kw):
        return [candump(T0 + t, cob, data, **kw) for t, cob, data in sorted(self.frames, key=lambda f: f[0])]


def q_path(k):
    return (0.2 + 0.001 * k, 0.1 - 0.002 * k, -0.05 + 0.001 * k, math.radians(-30 + k))


def check_samples(samples, poses, r):
    valid = [s for s in samples if s.valid]
    assert valid, "no valid sample"
    for s in valid:
        key = round(s.device_time - T0, 6) if s.device_time > 1e6 else round(s.device_time, 6)
        assert key in poses, f"sample at {s.device_time} answers no SYNC every node answered"
        q = poses[key]
        qq = [joint_of(n, counts_for(n, q[i])) for i, n in enumerate((1, 2, 3, 4))]
        p, quat = rig_fk(r, np.array(qq))
        assert np.allclose(s.position, p, atol=1e-9), (s.device_time, s.position, p)
    return valid


def booted_bus():
    b = Bus()
    for n in (1, 2, 3, 4):
        b.hb(0.0, n, 0x00)
        b.hb(0.0005, n, 0x7F)
    b.frames.append((0.001, 0x000, bytes((0x01, 0x00))))
    for n in (1, 2, 3, 4):
        b.hb(0.002, n, 0x05)
    return b


# --- tests ----------------------------------------------------------------------------------------
def test_clean_candump_session_gives_every_pose(tmp_path):
    b = booted_bus()
    b.run(0.01, 50, q_path)
    f = tmp_path / "clean.log"
    f.write_text("\n".join(b.candump()) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    valid = check_samples(samples, b.poses, rig())
    assert len(valid) == len(b.poses) == 50
    d = src.decoder.stats()
    assert d["wrong_dlc"] == d["unknown_ids"] == d["error_frames"] == 0


@pytest.mark.parametrize("extra", [" R", " T", " r"])
def test_candump_direction_field(tmp_path, extra):
    b = booted_bus()
    b.run(0.01, 20, q_path)
    f = tmp_path / "dir.log"
    f.write_text("\n".join(b.candump(extra=extra)) + "\n")
    samples, _ = replay_can_samples(f, rig(), heartbeat_ms=100)
    assert len(check_samples(samples, b.poses, rig())) == 20


def test_velocity_appended_and_big_counts_wrap(tmp_path):
    # feed encoder zeroed at 0: negative feed reads near 2**32 (u32 wrap), velocity 6030h (i16) appended
    enc = dict(ENC)
    enc[3] = (0, 1, 1e6, 1 << 32)
    text = RIG_TEXT.replace("zero = 500000", "zero = 0")
    b = booted_bus()
    b.enc = enc
    b.extra = {1: (-120).to_bytes(2, "little", signed=True), 3: b"\x10\x00\x00\x00"}
    b.run(0.01, 30, lambda k: (0.1, 0.0, -0.1 + 0.005 * k, 0.0))   # crosses 0 at k = 20
    f = tmp_path / "wrap.log"
    f.write_text("\n".join(b.candump()) + "\n")
    samples, src = replay_can_samples(f, rig(text), heartbeat_ms=100)
    valid = [s for s in samples if s.valid]
    assert len(valid) == 30
    feeds = [s.position[0] - 0.30 for s in valid]
    assert np.allclose(feeds, [-0.1 + 0.005 * k for k in range(30)], atol=1e-9)
    assert src.decoder.node[3].counts == counts_for(3, -0.1 + 0.005 * 29, enc)
    assert max(counts_for(3, -0.1, enc), 0) > 2**32 - 200000


def test_sixteen_bit_position_pdo_is_a_counted_fault(tmp_path):
    # CiA 406 6004h is 32 bits; a 2-byte TPDO is not a position this decoder guesses at
    b = booted_bus()
    b.run(0.01, 5, q_path)
    b.frames = [(t, c, d[:2] if c == 0x184 else d) for t, c, d in b.frames]
    f = tmp_path / "short.log"
    f.write_text("\n".join(b.candump()) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    d = src.decoder.stats()
    assert not any(s.valid for s in samples)
    assert d["wrong_dlc"] == 5 and any("0x184" in p and "2" in p for p in d["problems"])


def test_node_boots_midway_and_heartbeat_lost_and_regained(tmp_path):
    b = Bus()
    for n in (1, 2, 3):
        b.hb(0.0, n, 0x00)
        b.hb(0.001, n, 0x05)
    t = b.run(0.01, 20, q_path)                    # node 4 not there: no pose
    b.hb(t, 4, 0x00)                               # node 4 boots midway ...
    b.hb(t + 0.0005, 4, 0x7F)
    b.frames.append((t + 0.001, 0x000, bytes((0x01, 0x04))))
    b.hb(t + 0.002, 4, 0x05)                       # ... and is started
    t = b.run(t + 0.01, 20, q_path)
    t = b.run(t, 40, q_path, silent=(2,))          # node 2 vanishes for 0.4 s (> 2.5 heartbeats)
    b.hb(t, 2, 0x00)                               # and comes back through boot-up
    b.hb(t + 0.001, 2, 0x05)
    b.run(t + 0.01, 20, q_path)
    b.poses = {k: v for k, v in b.poses.items()}
    f = tmp_path / "midway.log"
    f.write_text("\n".join(b.candump()) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    valid = check_samples(samples, b.poses, rig())
    d = src.decoder.stats()
    assert len(valid) == 40
    assert d["nodes"][4]["bootups"] == 1 and d["nodes"][2]["bootups"] == 2
    assert d["lost_nodes"] == [] and d["recoveries"] >= 1
    # the pose turned invalid while node 2 was gone, and valid again after
    kinds = [s.valid for s in samples]
    assert False in kinds and kinds[-1]


def test_pre_operational_node_is_reported(tmp_path):
    b = booted_bus()
    b.state[3] = 0x7F                              # node 3 stays pre-operational: no PDOs, heartbeats 0x7F
    b.run(0.01, 30, q_path)
    f = tmp_path / "preop.log"
    f.write_text("\n".join(b.candump()) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    d = src.decoder.stats()
    assert not any(s.valid for s in samples)
    assert d["nodes"][3]["state"] == "pre-operational" and not d["nodes"][3]["lost"]
    assert any("node 3" in p and "pre-operational" in p for p in d["problems"])


JUNK = [
    "",
    "this is not candump",
    "# a comment line",
    "(1699999999.xyz) can0 181#00000000",
    "(1699999999.500000) can0 18G#00000000",
    "(1699999999.500000) can0 181#0011223344556677889900",   # 11 bytes in a classic frame
    "(1699999999.500000) can0 181#0A0B0C0",                  # odd number of hex digits
    "(1699999999.500000) can0",
    "(1699999999.500000) can0 181#00000000 X extra",
]


def test_junk_lines_are_counted_with_line_numbers_and_skipped(tmp_path):
    b = booted_bus()
    b.run(0.01, 40, q_path)
    lines = b.candump()
    at = {}
    for i, j in enumerate(JUNK):
        pos = 60 + 7 * i
        lines.insert(pos, j)
    for i, l in enumerate(lines):
        if l in JUNK and l:
            at.setdefault(l, i + 1)
    lines.append(candump(T0 + 0.5, 0x181, bytes(4))[:-3])      # truncated last line, no newline
    f = tmp_path / "junk.log"
    f.write_text("\n".join(lines))
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    valid = check_samples(samples, b.poses, rig())
    assert len(valid) == 40                                    # nothing valid lost
    d = src.extra_status()
    bad = d["bad_lines"]
    n_bad = sum(1 for j in JUNK if j) + 1
    assert bad == n_bad and src.status().errors == n_bad
    where = d["bad_line_log"]
    for l, n in at.items():
        assert any(w.startswith(f"line {n}:") for w in where), (n, l, where)
    assert any(w.startswith(f"line {len(lines)}:") for w in where)


def test_remote_fd_extended_and_error_frames(tmp_path):
    b = booted_bus()
    b.run(0.01, 10, q_path)
    lines = b.candump()
    lines += [
        candump(T0 + 0.2, 0x181, rtr=0),              # RTR of a TPDO: not a reading
        candump(T0 + 0.2, 0x181, rtr=4),
        candump(T0 + 0.2, 0x181, bytes(4), fd_flags=1),   # CAN FD: not CiA 301 classic
        candump(T0 + 0.2, 0x181, bytes(4), ext=True),     # 29-bit id 0x181 is no CANopen TPDO
        candump(T0 + 0.21, 0x004, bytes(8), err=True),    # controller problem
        candump(T0 + 0.22, 0x040, bytes(8), err=True),    # bus-off
    ]
    f = tmp_path / "odd.log"
    f.write_text("\n".join(lines) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    d = src.decoder.stats()
    assert len([s for s in samples if s.valid]) == 10
    assert d["unknown_ids"] == 4 and d["tpdo"] == 40
    assert d["error_frames"] == 2 and d["bus_off"] == 1
    assert any("controller problem" in p for p in d["problems"])
    assert samples[-1].valid is False
    assert src.extra_status()["bad_lines"] == 0


def test_out_of_order_timestamps(tmp_path):
    b = booted_bus()
    b.run(0.01, 30, q_path)
    lines = b.candump()
    i = next(k for k, l in enumerate(lines) if " 080#" in l and k > 40)
    lines[i], lines[i + 1] = lines[i + 1], lines[i]     # a TPDO logged before the SYNC it answers
    f = tmp_path / "ooo.log"
    f.write_text("\n".join(lines) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    valid = check_samples(samples, b.poses, rig())
    assert len(valid) >= 28
    hosts = [s.host_time_ns for s in samples]
    assert hosts == sorted(hosts)


def _asc(b, extra_lines=()):
    out = [ASC_HEADER.rstrip("\n")]
    for t, cob, data in sorted(b.frames, key=lambda f: f[0]):
        out.append(asc_line(t, cob, data, tx=(cob == 0x080 or cob == 0x000)))
    out[3:3] = list(extra_lines)
    out.append("End TriggerBlock")
    return "\n".join(out) + "\n"


def test_vector_asc_session(tmp_path):
    b = booted_bus()
    b.run(0.01, 30, q_path)
    f = tmp_path / "bus.asc"
    f.write_text(_asc(b))
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    assert len(check_samples(samples, b.poses, rig())) == 30
    assert src.decoder.stats()["heartbeat"] >= 12


def test_vector_asc_without_events_line_keeps_first_frame(tmp_path):
    b = booted_bus()
    b.run(0.01, 10, q_path)
    text = _asc(b).replace("internal events logged\n", "").replace("   0.000000 Start of measurement\n", "")
    text = text.replace("// version 9.0.0\n", "").replace("Begin Triggerblock Mon Nov 14 03:33:19.123 pm 2023\n", "")
    f = tmp_path / "bare.asc"
    f.write_text(text)
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    d = src.decoder.stats()
    assert d["nodes"][1]["bootups"] == 1 and d["heartbeat"] == sum(1 for _, c, _ in b.frames if c >= 0x700)


def test_vector_asc_junk_and_error_frames(tmp_path):
    b = booted_bus()
    b.run(0.01, 20, q_path)
    text = _asc(b)
    lines = text.splitlines()
    lines.insert(40, "   0.150000 1  181             Rx   d 4 0A 0B ZZ 0D")     # bad hex
    lines.insert(50, "   0.160000 1  ErrorFrame")
    lines.insert(60, "   0.170000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%")
    lines.insert(70, "   0.180000 1  181             Rx   d 4 0A 0B")            # short data
    lines.insert(75, "// a comment in the middle")
    f = tmp_path / "junk.asc"
    f.write_text("\n".join(lines) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    valid = check_samples(samples, b.poses, rig())
    assert len(valid) >= 19
    d = src.extra_status()
    assert d["error_frames"] == 1
    assert d["bad_lines"] >= 1 and any(w.startswith("line 41:") for w in d["bad_line_log"])


def test_lost_tpdo_does_not_mix_two_syncs(tmp_path):
    b = booted_bus()
    b.run(0.01, 30, q_path)
    drop = sorted(f for f in b.frames if f[1] == 0x181)[10]
    b.frames.remove(drop)
    b.poses.pop(round(drop[0] - 0.0002, 6))
    f = tmp_path / "lost.log"
    f.write_text("\n".join(b.candump()) + "\n")
    samples, src = replay_can_samples(f, rig(), heartbeat_ms=100)
    assert len(check_samples(samples, b.poses, rig())) == 29
    assert src.decoder.stats()["incomplete"] == 1
