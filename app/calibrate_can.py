"""Encoder zeroing: `toolpuppet calibrate can-zero` records the current counts as the rig's home pose.

    can_zero("can://slcan//dev/ttyACM0?bitrate=500000", rig="drill_rail")

Put the rig in its home pose (every joint at its `home` / `home_deg` value), hold it still and
run: the driver reads `samples` complete joint vectors, checks that the rig did not move (the
spread of each encoder within `max_spread_counts`), and writes each encoder's median count as its
`zero` into the rig file (calibration/rigs/<rig>.toml, or `output`). The file keeps its comments
and layout: only the `zero = …` line of each [[joint]] changes (one is added after `node = …`
where missing), and a `[provenance.can_zero]` table (method, when, source, samples, spread,
toolpuppet version: app.calib_files.provenance_entry) replaces the previous one at the end. The
new text is validated as a rig before it replaces the old file atomically (temporary file in the
same directory, fsync, rename).
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from toolpuppet.app.calib_files import atomic_write_text, provenance_entry, render_value
from toolpuppet.core.errors import ConfigError
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.rigs import load_rig, rig_from_text
from toolpuppet.drivers.uri import open_source

_JOINT = re.compile(r"^\s*\[\[\s*joint\s*\]\]\s*(#.*)?$")
_TABLE = re.compile(r"^\s*\[")
_ZERO = re.compile(r"^(\s*zero\s*=\s*)([^#\n]*?)(\s*(#.*)?)$")
_NODE = re.compile(r"^\s*node\s*=")


def set_zeros_in_text(text: str, zeros) -> str:
    """The rig file `text` with the `zero` of joint i set to zeros[i] (comments and layout kept)."""
    lines = text.splitlines(keepends=True)
    blocks = []               # (start, end) line ranges of the [[joint]] tables
    start = None
    for i, line in enumerate(lines):
        if _TABLE.match(line):
            if start is not None:
                blocks.append((start, i))
                start = None
            if _JOINT.match(line):
                start = i
    if start is not None:
        blocks.append((start, len(lines)))
    if len(blocks) != len(zeros):
        raise ConfigError("joint", f"the file has {len(blocks)} [[joint]] tables, {len(zeros)} zeros to write")
    for (a, b), z in sorted(zip(blocks, zeros), reverse=True):
        done = False
        for i in range(a, b):
            m = _ZERO.match(lines[i].rstrip("\n"))
            if m:
                eol = "\n" if lines[i].endswith("\n") else ""
                lines[i] = f"{m.group(1)}{int(z)}{m.group(3)}{eol}"
                done = True
                break
        if not done:
            at = next((i + 1 for i in range(a, b) if _NODE.match(lines[i])), a + 1)
            if at > 0 and not lines[at - 1].endswith("\n"):
                lines[at - 1] += "\n"
            lines.insert(at, f"zero = {int(z)}\n")
    return "".join(lines)


_PROVENANCE = re.compile(r"^\s*\[\s*provenance\.can_zero\s*\]\s*(#.*)?$")


def set_provenance_in_text(text: str, entry: dict) -> str:
    """The rig file `text` with its `[provenance.can_zero]` table (if any) replaced by `entry`,
    written at the end of the file."""
    lines = text.splitlines(keepends=True)
    out, skip = [], False
    for line in lines:
        if _TABLE.match(line):
            skip = bool(_PROVENANCE.match(line))
        if not skip:
            out.append(line)
    body = "".join(out).rstrip("\n") + "\n\n[provenance.can_zero]\n"
    return body + "".join(f"{k} = {render_value(v)}\n" for k, v in entry.items())


def _with_rig(source: str, rig_file: str) -> str:
    if "rig=" in source.split("?", 1)[-1] and "?" in source:
        return source
    return source + ("&" if "?" in source else "?") + f"rig={rig_file}"


def can_zero(source: str, rig: str = "drill_rail", *, output: str | None = None, samples: int = 20,
             timeout: float = 10.0, max_spread_counts: int = 4, dry_run: bool = False, out=print) -> int:
    """`toolpuppet calibrate can-zero --source URI --rig NAME [--output FILE] [--samples N] [--dry-run]`.

    Reads the rig's encoders through `source` (a can:// URI; its `rig=` option, if any, must name
    the same rig) and writes the home counts into the rig file. Returns an exit code: 0 written
    (or shown with dry_run), 1 no data / rig moving / file problem, 2 the source cannot open.
    """
    try:
        rig_obj, rig_path, text = load_rig(rig)
    except ConfigError as e:
        out(str(e))
        return 1
    target = Path(output) if output else rig_path
    vectors: list[list[int]] = []
    try:
        drv = open_source(_with_rig(source, str(rig_path)))
    except SourceError as e:
        out(str(e))
        return 2
    if drv.rig.n != rig_obj.n or drv.rig.nodes != rig_obj.nodes:
        out(f"the source reads nodes {drv.rig.nodes}, rig {rig_obj.name} has nodes {rig_obj.nodes}")
        return 1
    drv.decoder.on_vector = lambda seq, counts: vectors.append(list(counts))
    try:
        drv.open()
    except SourceError as e:
        out(str(e))
        return 2
    try:
        from toolpuppet.drivers.ring import RingBuffer
        drv.start(RingBuffer(256))
        end = time.monotonic() + timeout
        while len(vectors) < samples and time.monotonic() < end:
            time.sleep(0.01)
        status = drv.status()
    finally:
        drv.close()
    if len(vectors) < samples:
        lost = status.detail.get("lost_nodes") or []
        out(f"only {len(vectors)} of {samples} complete joint vectors in {timeout:g} s from {source}"
            + (f"; nodes {lost} silent" if lost else "") + f" ({status.line()})")
        return 1
    c = np.array(vectors[:samples], dtype=np.int64)
    rng = np.array([j.range for j in rig_obj.joints], dtype=np.int64)
    ref = c[0]
    d = np.mod(c - ref + rng // 2, rng) - rng // 2          # spread around the first, across a rollover
    spread = d.max(axis=0) - d.min(axis=0)
    if np.any(spread > max_spread_counts):
        moving = [f"{j.name} ({int(s)} counts)" for j, s in zip(rig_obj.joints, spread) if s > max_spread_counts]
        out(f"the rig moved while zeroing: {', '.join(moving)} > {max_spread_counts} counts; hold it still in the "
            "home pose and run again")
        return 1
    zeros = np.mod(ref + np.median(d, axis=0).round().astype(np.int64), rng)
    prov = provenance_entry("median of still joint vectors", drv.name, samples=samples,
                            note=f"largest spread {int(spread.max())} counts (limit {max_spread_counts})")
    try:
        new_text = set_provenance_in_text(set_zeros_in_text(text, zeros), prov)
        new_rig = rig_from_text(new_text, str(target))
    except ConfigError as e:
        out(f"cannot update {target}: {e}")
        return 1
    if [j.zero for j in new_rig.joints] != [int(z) for z in zeros]:
        out(f"cannot update {target}: the rewritten file does not read back the new zeros")
        return 1
    for j, old, z in zip(rig_obj.joints, [j.zero for j in rig_obj.joints], zeros):
        out(f"  {j.name} (node {j.node}): zero {old} → {int(z)}")
    if dry_run:
        out(f"dry run: {target} not changed")
        return 0
    try:
        atomic_write_text(target, new_text)
    except OSError as e:
        out(f"cannot write {target}: {e}")
        return 1
    out(f"home pose recorded in {target}")
    return 0
