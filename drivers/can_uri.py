"""The `can://<interface>/<channel>?…` URI: its target and the options both CAN sources take.

Shared by the live driver (drivers.can_encoders) and the log replay (drivers.can_log): which rig
(a name from calibration/rigs or a .toml path), its node ids, and how the decoder groups readings.
"""

from __future__ import annotations

from dataclasses import replace

from toolpuppet.core.errors import ConfigError
from toolpuppet.core.rig import Rig

from .base import Option, SourceError, number_option
from .rigs import DEFAULT_RIG, load_rig


def _nodes(text: str) -> tuple[int, ...]:
    v = tuple(int(x, 0) for x in text.split(",") if x.strip())
    if not v or not all(1 <= n <= 127 for n in v) or len(set(v)) != len(v):
        raise ValueError("needs distinct node ids 1..127, comma-separated, one per rig joint in joint order")
    return v


COMMON_OPTIONS = {
    "rig": Option(str, DEFAULT_RIG, "rig description: a name from calibration/rigs or a .toml path"),
    "nodes": Option(_nodes, None, "node ids per joint, in joint order (default: the rig file's)"),
    "mode": Option(str, None, "sync (TPDOs answer SYNC) or event (encoders' own timer)", ("sync", "event")),
    # at most what a rig file's [bus] takes (core.rig): the heartbeat is CiA 301's 16-bit 1017h, ms
    "window_ms": Option(number_option(0, 10_000), None, "event mode: one joint vector spans at most this long"),
    "heartbeat_ms": Option(number_option(0, 65_535, lo_open=True), None,
                           "the nodes' heartbeat period (lost after 2.5 periods)"),
    "pdo": Option(int, None, "TPDO number carrying 6004h, 1..4", ("1", "2", "3", "4")),
}


def rig_with_nodes(rig: Rig, nodes) -> Rig:
    """`rig` with the node ids of `nodes=` (one per joint), or unchanged for None."""
    if nodes is None:
        return rig
    if len(nodes) != rig.n:
        raise SourceError(f"nodes= gives {len(nodes)} node ids but rig {rig.name} has {rig.n} joints "
                          f"({', '.join(j.name for j in rig.joints)})")
    return replace(rig, joints=tuple(replace(j, node=n) for j, n in zip(rig.joints, nodes)))


def load_rig_option(name: str) -> tuple[Rig, str]:
    """(rig, file text) for `rig=`; a bad rig file is a SourceError."""
    try:
        rig, path, text = load_rig(name)
    except ConfigError as e:
        raise SourceError(f"can:// rig: {e}") from None
    return rig, text


def split_target(target: str) -> tuple[str, str]:
    """(interface, channel) of `<interface>/<channel>`; the interface lower-cased."""
    interface, sep, channel = target.partition("/")
    if not interface or not sep or not channel:
        raise SourceError(f"can:// needs <interface>/<channel>, e.g. can://socketcan/can0, can://virtual/rig0, "
                          f"can://slcan//dev/ttyACM0 or can://log/<session dir or .log file>; got {target!r}")
    return interface.lower(), channel
