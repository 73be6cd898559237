"""CANopen frames an encoder rig needs (CiA 301 services, CiA 406 position): pure encode/decode.

A frame here is `(cob_id, data: bytes)`; no python-can, no I/O. Decoders raise `FrameError`
(a ValueError) on a frame whose length does not fit the service.

    NMT        COB 0x000, [command, node]  (node 0 = all); start 0x01, stop 0x02,
               pre-operational 0x80, reset node 0x81, reset communication 0x82
    SYNC       COB 0x080, no data, or one counter byte 1..240 (CiA 301 1019h)
    EMCY       COB 0x080 + node, 8 bytes: error code u16 LE, error register u8, 5 manufacturer bytes
    TPDO1..4   COB 0x180 / 0x280 / 0x380 / 0x480 + node; CiA 406 position value 6004h as u32 LE
               in bytes 0–3 (DLC ≥ 4: rotary encoders send 4, linear sensors often more)
    heartbeat  COB 0x700 + node, 1 byte state: 0x00 boot-up, 0x04 stopped, 0x05 operational,
               0x7F pre-operational
    SDO        COB 0x580 + node (server → client), 0x600 + node (client → server): classified only
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO_BASE = {1: 0x180, 2: 0x280, 3: 0x380, 4: 0x480}
RPDO_BASE = {1: 0x200, 2: 0x300, 3: 0x400, 4: 0x500}
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
HEARTBEAT_BASE = 0x700

# NMT commands
NMT_START, NMT_STOP, NMT_PREOP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_COMMANDS = {NMT_START: "start", NMT_STOP: "stop", NMT_PREOP: "pre-operational",
                NMT_RESET_NODE: "reset node", NMT_RESET_COMM: "reset communication"}
# Heartbeat (NMT) states
BOOTUP, STOPPED, OPERATIONAL, PREOPERATIONAL = 0x00, 0x04, 0x05, 0x7F
STATES = {BOOTUP: "boot-up", STOPPED: "stopped", OPERATIONAL: "operational", PREOPERATIONAL: "pre-operational"}

SYNC_COUNTER_MAX = 240

_U32 = struct.Struct("<I")
_EMCY = struct.Struct("<HB5s")


class FrameError(ValueError):
    """A frame that does not fit its service (wrong length, bad value)."""


def _node(node: int, allow_zero: bool = False) -> int:
    if not isinstance(node, int) or not ((0 if allow_zero else 1) <= node <= 127):
        raise ValueError(f"CANopen node id must be {'0' if allow_zero else '1'}..127, not {node!r}")
    return node


# --- NMT -----------------------------------------------------------------------------------------
def nmt_frame(command: int, node: int = 0) -> tuple[int, bytes]:
    """NMT command to `node` (0 = every node)."""
    if command not in NMT_COMMANDS:
        raise ValueError(f"unknown NMT command 0x{command:02X}")
    return NMT_ID, bytes((command, _node(node, allow_zero=True)))


def decode_nmt(data: bytes) -> tuple[int, int]:
    """(command, node) of an NMT frame."""
    if len(data) != 2:
        raise FrameError(f"NMT frame needs 2 bytes, has {len(data)}")
    cmd, node = data[0], data[1]
    if cmd not in NMT_COMMANDS or node > 127:
        raise FrameError(f"NMT frame {data.hex()} names no command/node")
    return cmd, node


# --- SYNC ----------------------------------------------------------------------------------------
def sync_frame(counter: int | None = None) -> tuple[int, bytes]:
    """SYNC, without a counter or with one in 1..240."""
    if counter is None:
        return SYNC_ID, b""
    if not 1 <= counter <= SYNC_COUNTER_MAX:
        raise ValueError(f"SYNC counter must be 1..{SYNC_COUNTER_MAX}, not {counter}")
    return SYNC_ID, bytes((counter,))


def decode_sync(data: bytes) -> int | None:
    """The SYNC counter, or None for a SYNC without one."""
    if len(data) == 0:
        return None
    if len(data) != 1 or not 1 <= data[0] <= SYNC_COUNTER_MAX:
        raise FrameError(f"SYNC frame carries {len(data)} bytes ({data.hex()}); expected none or a counter 1..240")
    return data[0]


def next_sync_counter(counter: int) -> int:
    """The counter after `counter` (1..240, wrapping to 1)."""
    return counter % SYNC_COUNTER_MAX + 1


# --- heartbeat -----------------------------------------------------------------------------------
def heartbeat_frame(node: int, state: int) -> tuple[int, bytes]:
    if state not in STATES:
        raise ValueError(f"unknown NMT state 0x{state:02X}")
    return HEARTBEAT_BASE + _node(node), bytes((state,))


def decode_heartbeat(data: bytes) -> int:
    """The NMT state of a heartbeat / boot-up frame (bit 7, the node-guarding toggle, is ignored)."""
    if len(data) != 1:
        raise FrameError(f"heartbeat needs 1 byte, has {len(data)}")
    state = data[0] & 0x7F
    if state not in STATES:
        raise FrameError(f"heartbeat state 0x{data[0]:02X} is not a CANopen NMT state")
    return state


# --- EMCY ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Emcy:
    node: int
    code: int          # error code (CiA 301 table: 0x0000 reset / no error, 0x1000 generic, 0x5000 device hardware …)
    register: int      # error register 1001h
    manufacturer: bytes

    def text(self) -> str:
        what = "error reset" if self.code == 0 else EMCY_CLASSES.get(self.code & 0xFF00, EMCY_CLASSES.get(self.code & 0xF000, "error"))
        return (f"node {self.node} EMCY 0x{self.code:04X} ({what}), register 0x{self.register:02X}, "
                f"data {self.manufacturer.hex()}")


EMCY_CLASSES = {0x1000: "generic error", 0x2000: "current", 0x3000: "voltage", 0x4000: "temperature",
                0x5000: "device hardware", 0x6000: "device software", 0x7000: "additional modules",
                0x8000: "monitoring", 0x8100: "communication", 0x8200: "protocol error",
                0x9000: "external error", 0xF000: "additional functions", 0xFF00: "device specific"}


def emcy_frame(node: int, code: int, register: int = 0, manufacturer: bytes = b"") -> tuple[int, bytes]:
    if not (0 <= code <= 0xFFFF and 0 <= register <= 0xFF and len(manufacturer) <= 5):
        raise ValueError("EMCY: code u16, register u8, up to 5 manufacturer bytes")
    return EMCY_BASE + _node(node), _EMCY.pack(code, register, manufacturer.ljust(5, b"\0"))


def decode_emcy(node: int, data: bytes) -> Emcy:
    if len(data) != 8:
        raise FrameError(f"EMCY needs 8 bytes, has {len(data)}")
    code, reg, mfr = _EMCY.unpack(data)
    return Emcy(node, code, reg, mfr)


# --- TPDO position (CiA 406) ---------------------------------------------------------------------
def position_frame(node: int, counts: int, *, pdo: int = 1, extra: bytes = b"") -> tuple[int, bytes]:
    """TPDO with the position value 6004h (u32 LE, bytes 0–3), optionally followed by `extra` bytes."""
    if pdo not in TPDO_BASE:
        raise ValueError(f"TPDO number must be 1..4, not {pdo}")
    if len(extra) > 4:
        raise ValueError("a classic CAN frame holds 8 bytes: at most 4 after the position")
    return TPDO_BASE[pdo] + _node(node), _U32.pack(int(counts) & 0xFFFFFFFF) + bytes(extra)


def decode_position(data: bytes) -> int:
    """Position counts (u32) of a CiA 406 TPDO; DLC must be 4..8."""
    if not 4 <= len(data) <= 8:
        raise FrameError(f"position TPDO needs 4..8 bytes, has {len(data)}")
    return _U32.unpack_from(data)[0]


# --- classification ------------------------------------------------------------------------------
def classify(cob_id: int) -> tuple[str, int]:
    """(service, node) of an 11-bit COB-ID: service is one of nmt, sync, emcy, tpdo1..4, rpdo1..4,
    sdo_tx, sdo_rx, heartbeat, unknown (node 0 where the service has none)."""
    if cob_id == NMT_ID:
        return "nmt", 0
    if cob_id == SYNC_ID:
        return "sync", 0
    if not 0 <= cob_id <= 0x7FF:
        return "unknown", 0
    fn, node = cob_id & 0x780, cob_id & 0x7F
    if node == 0:
        return "unknown", 0
    if fn == EMCY_BASE:
        return "emcy", node
    for k, base in TPDO_BASE.items():
        if fn == base:
            return f"tpdo{k}", node
    for k, base in RPDO_BASE.items():
        if fn == base:
            return f"rpdo{k}", node
    if fn == SDO_TX_BASE:
        return "sdo_tx", node
    if fn == SDO_RX_BASE:
        return "sdo_rx", node
    if fn == HEARTBEAT_BASE:
        return "heartbeat", node
    return "unknown", node
