"""BVH motion capture: a strict parser of the text and the batched forward kinematics of its frames.

A BVH file is a HIERARCHY (joints with an OFFSET from the parent, a CHANNELS list, children and
End Sites) then MOTION: `Frames: N`, `Frame Time: dt` and N lines of as many numbers as the
hierarchy has channels. Rotation channels are Euler angles in degrees applied in the listed
order, R = R_c1 · R_c2 · R_c3 (standard BVH), position channels translate the joint (the root).
FK: T_j = T_parent · [R_j | offset_j + position_j]. Parsing is pure (text in); reading the file is
the caller's (app/mocap.py). Every refusal is one BvhError line naming the file, the line and the
joint where there is one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ToolpuppetError
from .rotations import axis_rotation

_ROT = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


class BvhError(ToolpuppetError):
    """A BVH file refused: `file: line N: joint J: reason` (the parts that are known)."""

    def __init__(self, reason: str, *, file: str | None = None, line: int | None = None,
                 joint: str | None = None) -> None:
        self.reason, self.file, self.line, self.joint = reason, file, line, joint
        parts = [file, None if line is None else f"line {line}", None if joint is None else f"joint {joint}", reason]
        super().__init__(": ".join(p for p in parts if p))


@dataclass(frozen=True)
class BvhClip:
    """A parsed BVH: joints in file order (parents before children), their offsets and channels,
    End Sites (parent joint, offset), and the motion (N, C) in file units and degrees."""

    file: str
    names: tuple[str, ...]
    parents: np.ndarray            # (J,) int, −1 for the root
    offsets: np.ndarray            # (J, 3)
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, np.ndarray], ...]
    frame_time: float
    motion: np.ndarray             # (N, C)

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    def index(self, name: str) -> int:
        return self.names.index(name)


class _Tokens:
    """Whitespace tokens with their line numbers."""

    def __init__(self, text: str, file: str) -> None:
        self.file = file
        self.toks = [(tok, n) for n, line in enumerate(text.splitlines(), 1) for tok in line.split()]
        self.i = 0

    def peek(self) -> str | None:
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    @property
    def line(self) -> int:
        return self.toks[min(self.i, len(self.toks) - 1)][1] if self.toks else 1

    def take(self, what: str, joint: str | None = None) -> str:
        if self.i >= len(self.toks):
            raise BvhError(f"file ends where {what} was expected", file=self.file, line=self.line, joint=joint)
        tok = self.toks[self.i][0]
        self.i += 1
        return tok

    def expect(self, word: str, joint: str | None = None) -> None:
        line = self.line
        tok = self.take(repr(word), joint)
        if tok != word:
            raise BvhError(f"expected {word!r}, found {tok!r}", file=self.file, line=line, joint=joint)

    def number(self, what: str, joint: str | None = None) -> float:
        line = self.line
        tok = self.take(what, joint)
        try:
            v = float(tok)
        except ValueError:
            raise BvhError(f"{what}: {tok!r} is not a number", file=self.file, line=line, joint=joint) from None
        if not np.isfinite(v):
            raise BvhError(f"{what}: {tok!r} is not finite", file=self.file, line=line, joint=joint)
        return v


def parse_bvh(text: str, file: str = "<bvh>") -> BvhClip:
    """Parse BVH text strictly (see the module doc); raise BvhError naming file, line and joint."""
    tk = _Tokens(text, file)
    tk.expect("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []
    ends: list[tuple[int, np.ndarray]] = []

    def joint(parent: int, keyword: str) -> None:
        line = tk.line
        name = tk.take("a joint name")
        if name in names:
            raise BvhError("joint name used twice", file=file, line=line, joint=name)
        if name in ("{", "}"):
            raise BvhError(f"{keyword} without a name", file=file, line=line)
        me = len(names)
        names.append(name)
        parents.append(parent)
        tk.expect("{", name)
        tk.expect("OFFSET", name)
        offsets.append(tuple(tk.number(f"OFFSET {a}", name) for a in "xyz"))
        tk.expect("CHANNELS", name)
        line = tk.line
        count = tk.number("the CHANNELS count", name)
        if count != int(count) or not 0 <= count <= 6:
            raise BvhError(f"CHANNELS count {tk.toks[tk.i - 1][0]!r} is not 0 to 6", file=file, line=line, joint=name)
        chans = tuple(tk.take("a channel name", name) for _ in range(int(count)))
        bad = [c for c in chans if c not in _ROT and c not in _POS]
        if bad:
            raise BvhError(f"unknown channel {bad[0]!r} (Xposition … Zrotation)", file=file, line=line, joint=name)
        if len(set(chans)) != len(chans):
            raise BvhError("a channel is listed twice", file=file, line=line, joint=name)
        channels.append(chans)
        while True:
            line = tk.line
            tok = tk.take("JOINT, End Site or '}'", name)
            if tok == "}":
                return
            if tok == "JOINT":
                joint(me, "JOINT")
            elif tok == "End":
                tk.expect("Site", name)
                tk.expect("{", name)
                tk.expect("OFFSET", name)
                ends.append((me, np.array([tk.number(f"End Site OFFSET {a}", name) for a in "xyz"])))
                tk.expect("}", name)
            else:
                raise BvhError(f"expected JOINT, End Site or '}}', found {tok!r}", file=file, line=line, joint=name)

    tk.expect("ROOT")
    joint(-1, "ROOT")
    if tk.peek() == "ROOT":
        raise BvhError("a second ROOT: one skeleton per file is read", file=file, line=tk.line)
    tk.expect("MOTION")
    tk.expect("Frames:")
    line = tk.line
    n = tk.number("the frame count")
    if n != int(n) or n < 0:
        raise BvhError(f"frame count {n:g} is not a whole number", file=file, line=line)
    n = int(n)
    tk.expect("Frame")
    tk.expect("Time:")
    line = tk.line
    dt = tk.number("the frame time")
    if not dt > 0.0:
        raise BvhError(f"frame time {dt:g} s is not positive", file=file, line=line)
    if n == 0:
        raise BvhError("no frames (Frames: 0)", file=file, line=line)
    c = sum(len(ch) for ch in channels)
    rest = tk.toks[tk.i:]
    first_line = rest[0][1] if rest else tk.line + 1
    # the frame lines: each holds exactly C numbers
    by_line: dict[int, list[str]] = {}
    for tok, ln in rest:
        by_line.setdefault(ln, []).append(tok)
    rows = list(by_line.items())
    if len(rows) != n:
        raise BvhError(f"Frames: {n} but {len(rows)} frame lines follow", file=file, line=first_line)
    motion = np.empty((n, c))
    for k, (ln, toks) in enumerate(rows):
        if len(toks) != c:
            raise BvhError(f"frame {k} has {len(toks)} values, the hierarchy has {c} channels", file=file, line=ln)
        try:
            motion[k] = [float(t) for t in toks]
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            raise BvhError(f"frame {k}: {bad!r} is not a number", file=file, line=ln) from None
    if not np.isfinite(motion).all():
        k, col = np.argwhere(~np.isfinite(motion))[0]
        raise BvhError(f"frame {k}: a value is not finite ({_channel_name(channels, names, col)})",
                       file=file, line=rows[k][0])
    return BvhClip(file, tuple(names), np.array(parents, dtype=int), np.array(offsets, dtype=float),
                   tuple(channels), tuple(ends), float(dt), motion)


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def _channel_name(channels, names, col: int) -> str:
    k = 0
    for name, ch in zip(names, channels):
        if col < k + len(ch):
            return f"{name} {ch[col - k]}"
        k += len(ch)
    return f"column {col}"


def bvh_local(clip: BvhClip) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, every joint's local rotation (N, J, 3, 3) and translation (N, J, 3): the OFFSET
    plus any position channels."""
    n, j = clip.n_frames, len(clip.names)
    rot = np.broadcast_to(np.eye(3), (n, j, 3, 3)).copy()
    trans = np.broadcast_to(clip.offsets, (n, j, 3)).copy()
    col = 0
    for k, chans in enumerate(clip.channels):
        for ch in chans:
            v = clip.motion[:, col]
            if ch in _ROT:
                rot[:, k] = rot[:, k] @ axis_rotation(np.eye(3)[_ROT[ch]], np.radians(v))
            else:
                trans[:, k, _POS[ch]] += v
            col += 1
    return rot, trans


def bvh_fk(clip: BvhClip, rest: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World joint positions (N, J, 3), rotations (N, J, 3, 3) and End Site positions (N, E, 3), in
    the file's axes and units. `rest`: the hierarchy's rest pose instead (one frame, no channels)."""
    if rest:
        n, j = 1, len(clip.names)
        rot = np.broadcast_to(np.eye(3), (1, j, 3, 3)).copy()
        trans = clip.offsets[None].copy()
    else:
        rot, trans = bvh_local(clip)
        n, j = rot.shape[:2]
    wr = np.empty_like(rot)
    wp = np.empty((n, j, 3))
    for k, p in enumerate(clip.parents):     # file order: parents come first
        if p < 0:
            wr[:, k], wp[:, k] = rot[:, k], trans[:, k]
        else:
            wr[:, k] = wr[:, p] @ rot[:, k]
            wp[:, k] = wp[:, p] + (wr[:, p] @ trans[:, k, :, None])[..., 0]
    ends = np.stack([wp[:, p] + (wr[:, p] @ off[:, None])[..., 0] for p, off in clip.end_sites], axis=1) \
        if clip.end_sites else np.zeros((n, 0, 3))
    return wp, wr, ends
