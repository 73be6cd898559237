"""The AprilTag tag36h11 family: code words and marker images, taken from the installed depthai.

depthai ships the AprilTag 3 library (AprilRobotics/apriltag, BSD-2-Clause, © The Regents of the
University of Michigan) compiled into its core library, including the tag36h11 code table: 587
36-bit words stored as little-endian u64. `codes()` finds that table in the installed binary by its
first two published words (0xd7e00984b, 0xdda664ca7) and checks it: 587 words, each < 2³⁶ and the
published last word 0xe8b772fe0. Nothing of the library is copied into this project; only the
layout of the 36 data bits is described here (AprilTag 3's tag36h11: a 10×10 image, a 1-pixel
white outer border, a 1-pixel black border, the 6×6 data bits inside). Bit i (most significant
first) sits at cell (bit_x[i], bit_y[i]) of the 8×8 black-bordered square; the layout is four
copies of a 9-bit triangle — row 1 x = 1…5, row 2 x = 2…4, row 3 x = 3 — each turned 90°
clockwise from the last. The tests check that depthai's own detector decodes every rendered id.

    im = tag_image(7)              # (10, 10) uint8, 0 black / 255 white, upright
    marker = tag_image(7, 200)     # scaled to 200 × 200 pixels (nearest neighbour)
"""

from __future__ import annotations

import functools
import glob
import importlib.util
import os
import struct

import numpy as np

NCODES = 587
NBITS = 36
FIRST = (0x0000000D7E00984B, 0x0000000DDA664CA7)
LAST = 0x0000000E8B772FE0
TOTAL_WIDTH = 10          # cells, including the white outer border
BORDER_START = 1          # the black square starts one cell in


def _bit_layout() -> tuple[np.ndarray, np.ndarray]:
    tri = [(x, 1) for x in range(1, 6)] + [(x, 2) for x in range(2, 5)] + [(3, 3)]
    xs, ys = [], []
    pts = tri
    for _ in range(4):
        xs += [p[0] for p in pts]
        ys += [p[1] for p in pts]
        pts = [(7 - y, x) for x, y in pts]           # 90° clockwise in the 8×8 square (y down)
    return np.array(xs), np.array(ys)


BIT_X, BIT_Y = _bit_layout()


def _depthai_libraries() -> list[str]:
    # found, not imported: importing depthai initialises its USB layer (and warns without USB)
    spec = importlib.util.find_spec("depthai")
    if spec is None or spec.origin is None:
        raise ImportError("the tag36h11 code table is read from the installed depthai; "
                          "install it with `pip install toolpuppet[oak]`")
    here = os.path.dirname(spec.origin)
    cands = glob.glob(os.path.join(here, "depthai.libs", "libdepthai*.so*"))
    cands += glob.glob(os.path.join(here, "depthai", "*.so*")) + [spec.origin]
    return [c for c in cands if os.path.isfile(c)]


@functools.lru_cache(maxsize=1)
def codes() -> tuple[int, ...]:
    """The 587 tag36h11 code words, read from the installed depthai library (see the module doc)."""
    key = struct.pack("<QQ", *FIRST)
    for path in _depthai_libraries():
        with open(path, "rb") as f:
            data = f.read()
        i = data.find(key)
        while i >= 0:
            if i + 8 * NCODES <= len(data):
                words = struct.unpack_from(f"<{NCODES}Q", data, i)
                if words[-1] == LAST and all(w < (1 << NBITS) for w in words):
                    return words
            i = data.find(key, i + 1)
    raise RuntimeError("the tag36h11 code table was not found in the installed depthai libraries")


def tag_cells(tag_id: int) -> np.ndarray:
    """(10, 10) uint8 image of tag `tag_id`: 255 white, 0 black, row 0 the top of the upright tag."""
    words = codes()
    if not 0 <= tag_id < len(words):
        raise ValueError(f"tag36h11 ids are 0…{len(words) - 1}, not {tag_id}")
    code = words[tag_id]
    im = np.zeros((TOTAL_WIDTH, TOTAL_WIDTH), np.uint8)
    im[0, :] = im[-1, :] = im[:, 0] = im[:, -1] = 255
    for i in range(NBITS):
        if code >> (NBITS - 1 - i) & 1:
            im[BORDER_START + BIT_Y[i], BORDER_START + BIT_X[i]] = 255
    return im


def tag_image(tag_id: int, pixels: int | None = None) -> np.ndarray:
    """The marker image, optionally scaled to `pixels` × `pixels` (a multiple of 10 keeps cells equal)."""
    im = tag_cells(tag_id)
    if pixels is None:
        return im
    idx = (np.arange(pixels) * TOTAL_WIDTH) // pixels
    return im[idx][:, idx]


def hamming_min_distance(ids: np.ndarray | None = None) -> int:
    """Smallest Hamming distance between the words `ids` (default all) under the 4 rotations —
    tag36h11 promises ≥ 11; used by the tests to check the table found in the binary."""
    words = np.array(codes() if ids is None else [codes()[i] for i in ids], dtype=np.uint64)
    bits = ((words[:, None] >> np.arange(NBITS - 1, -1, -1, dtype=np.uint64)) & np.uint64(1)).astype(np.uint8)
    grid = np.zeros((len(words), 6, 6), np.uint8)
    grid[:, BIT_Y - 1, BIT_X - 1] = bits
    rots = [np.rot90(grid, k, axes=(1, 2)).reshape(len(words), -1) for k in range(4)]
    base = rots[0].astype(np.int16)
    best = NBITS
    for k, r in enumerate(rots):
        d = np.abs(base[:, None, :] - r[None, :, :].astype(np.int16)).sum(-1)
        if k == 0:
            np.fill_diagonal(d, NBITS)
        best = min(best, int(d.min()))
    return best
