"""Shared helpers for the CAN tests (not a test module)."""

import itertools
import time

import numpy as np

from toolpuppet.core.rig import rig_fk
from toolpuppet.core.rotations import quat_angle

_ids = itertools.count()


def channel_name(tag: str) -> str:
    """A virtual-bus channel no other test shares."""
    return f"tp-test-{tag}-{next(_ids)}-{time.monotonic_ns()}"


def capture_groups(drv):
    """seq → counts of every joint vector the driver turned into a valid pose."""
    groups = {}
    drv.decoder.on_group = lambda seq, counts, q: groups.__setitem__(seq, tuple(int(c) for c in counts))
    return groups


def pose_errors(emu, samples, groups):
    """(position error m, angle error deg) of each valid sample against FK of the emulated joints."""
    by_counts = {}
    for idx, counter, t, q, counts, *_ in list(emu.history):
        by_counts.setdefault(tuple(int(c) for c in counts), q)
    pe, ae = [], []
    for s in samples:
        if not s.valid:
            continue
        c = groups[s.seq]
        assert c in by_counts, f"sample {s.seq}: counts {c} were never sent together (mixed vector)"
        p, q = rig_fk(emu.rig, by_counts[c])
        pe.append(float(np.linalg.norm(s.position - p)))
        ae.append(float(np.degrees(quat_angle(s.orientation, q))))
    return np.array(pe), np.array(ae)
