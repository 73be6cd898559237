"""`toolpuppet calibrate posture --from-bvh`: a profile's posture map fitted to real actors.

The clips are imported for the profile (app.mocap), fitted and refined against the animated avatar
(core.mocap_fit) with each clip's last frames held out, and the model (a learned map), the table or
the constants (a function map: its expressions are the structure, kept as written) and the profile
written like every calibration (app.calib_files: atomic, validated, with provenance).

A clip argument may name what of it to fit: ``FILE@mirror`` (the actor mirrored left ↔ right, his
other hand's work as the profile's hand's) and ``FILE@FIRST-LAST`` (only those frames, e.g. where
the tool's hand is at work; never held-out ones), as in ``washing.bvh@38-52 washing.bvh@mirror@0-27``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from toolpuppet.core.bvh import BvhError
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.mocap_fit import (HELD_OUT_SHARE, MEASURED, SLIDES, ActorClip, authored_outputs, chosen_frames,
                                       fit_profile_to_actors, fitted_function, held_out_frames)
from toolpuppet.core.posture_map import FunctionMap
from toolpuppet.core.posture_measure import ANGLES, MEASURES
from toolpuppet.core.posture_offsets import VOCABULARY

from .calib_files import atomic_write_bytes, provenance_entry, save_learned_model, write_profile, write_profile_reported
from .calibrate import Out
from .mocap import import_mocap
from .profiles import load_profile, read_toml, resolve_profile


def _unit(name: str) -> tuple[float, str]:
    """How a posture name prints: degrees, millimetres, percent, or as it is (a blend parameter)."""
    if name in ANGLES:
        return float(np.degrees(1.0)), "deg"
    if name in MEASURES or name in SLIDES:
        return 1000.0, "mm"
    return (100.0, "%") if name == "head_follow" else (1.0, "")


@dataclass(frozen=True)
class ClipSpec:
    """One ``--from-bvh`` argument: the file, mirrored or not, and the frames to fit (None: all
    but the held-out ones)."""

    path: str
    mirror: bool = False
    frames: tuple[int, int] | None = None

    def label(self) -> str:
        name = Path(self.path).name + (" mirrored" if self.mirror else "")
        return name if self.frames is None else f"{name} frames {self.frames[0]}-{self.frames[1]}"

    def rows(self) -> np.ndarray | None:
        return None if self.frames is None else np.arange(self.frames[0], self.frames[1] + 1)


_OPTION = re.compile(r"mirror|(\d+)-(\d+)")


def parse_clip_spec(text: str) -> ClipSpec:
    """``FILE[@mirror][@FIRST-LAST]`` (module doc); trailing ``@`` pieces that are not options
    belong to the file name."""
    parts = text.split("@")
    mirror, frames = False, None
    while len(parts) > 1 and (m := _OPTION.fullmatch(parts[-1])):
        parts.pop()
        if m.group(1) is None:
            mirror = True
        else:
            first, last = int(m.group(1)), int(m.group(2))
            if last <= first:
                raise ConfigError(None, f"frames {first}-{last}: the last frame must come after the first",
                                  file="@".join(parts))
            frames = (first, last)
    return ClipSpec("@".join(parts), mirror, frames)


def _filled(v: np.ndarray) -> np.ndarray:
    """A measure with its undefined frames (head_follow toward a target straight ahead) filled by
    linear interpolation over time (held at the ends)."""
    ok = np.isfinite(v)
    if ok.all():
        return v
    k = np.arange(len(v))
    return np.interp(k, k[ok], v[ok])


def calibrate_posture_from_bvh(tool: str, clips: Sequence[str], output: str | None = None, *,
                               outputs: Sequence[str] | None = None, held_out: float = HELD_OUT_SHARE,
                               rounds: int = 2, table: int | None = None, out: Out = print) -> int:
    """Fit `tool`'s posture map (blend parameters → the posture vocabulary) to real actors.

    CLI: ``toolpuppet calibrate posture --tool NAME --from-bvh A.bvh B.bvh@mirror … [--outputs a,b]
    [--held-out 0.3] [--output FILE]``. Each clip (`parse_clip_spec`) is imported for the profile
    (app.mocap); its last `held_out` share of frames is never fitted on (core.mocap_fit) and the
    split is written in the provenance note. A learned map's outputs: the vocabulary the animator
    applies (core.posture_offsets) as the actor measures it, each sliding grip's slide along the
    handle as the import fitted it (core.grip.SLIDE_OUTPUTS), plus the profile's two blend
    parameters (the actor's measure where the name is one, e.g. the bat's `twist`; else the
    profile's current map, so the halves blend as before). A function map keeps its expressions
    (its outputs; `outputs` may not be given) and gets its constants fitted; so does a function
    joined to a learned map (``learned.plus = "function"``) where `outputs` names exactly its
    outputs (a sliding grip's ``grip_slide_r = "a + b * Z"``), the learned map left as it is and
    the fit recorded in [provenance.posture_plus]. Either is refined
    `rounds` times against the animated avatar (core.mocap_fit.fit_profile_to_actors). The model
    (.npz, never pickle) and the profile are written atomically; a failed profile write leaves the
    model as it was. `table` (``--table N``): a table of N nodes spread evenly over the fitted
    frames' range of the profile's one input instead (core.mocap_fit.fit_table), written into the
    profile's [posture.table].
    """
    try:
        specs = [parse_clip_spec(c) for c in clips]
        path = resolve_profile(tool)
        profile = load_profile(path)
        takes = [import_mocap(c.path, profile, mirror=c.mirror) for c in specs]
    except (ConfigError, BvhError) as e:
        out(f"cannot load: {e}")
        return 2
    function = profile.posture if isinstance(profile.posture, FunctionMap) and table is None else None
    if function is not None and outputs:
        out("cannot fit: a function map fits its own expressions' outputs; --outputs is for a learned map")
        return 2
    inputs = tuple(profile.posture.inputs)
    authored = authored_outputs(profile)          # a joined table's, which no fit changes
    part = None if function is not None or table is not None or not outputs else fitted_function(profile, outputs)
    if part is not None:                          # a joined function's constants, the learned map as it is
        function, authored = part, ()
    if table is not None and (len(inputs) != 1 or authored):
        out(f"cannot fit: --table fits the whole map of a profile of one blend input ({profile.name}: "
            f"{', '.join(inputs)}{', joined with an authored part' if authored else ''})")
        return 2
    halves = () if part is not None else tuple(h for h in (profile.upper.param, profile.lower.param)
                                               if h is not None and h not in authored)
    measured = [v for v in (*VOCABULARY, *SLIDES) if all(v in t.posture and np.isfinite(t.posture[v]).any() for t in takes)]
    vocab = (function.outputs if function is not None else
             tuple(outputs) if outputs else tuple(v for v in measured if v not in authored))
    unknown = [v for v in vocab if v not in MEASURED and not (function is not None and v in halves)]
    if unknown:
        out(f"cannot fit: --outputs {unknown[0]!r} is not a measured posture name ({', '.join(MEASURED)})")
        return 2
    fixed = [v for v in vocab if v in authored]
    if fixed:
        out(f"cannot fit: --outputs {fixed[0]!r} is authored in the profile (posture.learned.plus), not fitted")
        return 2
    missing = [v for v in vocab if v not in measured and v not in halves]
    if missing:
        out(f"cannot fit: {missing[0]!r} is not measured on every clip (a clip without a head joint has no "
            f"head_follow)")
        return 2
    names = vocab + tuple(h for h in halves if h not in vocab)
    clips = []
    for spec, take in zip(specs, takes):
        x = np.stack([np.asarray(take.blend[i], float) for i in inputs], axis=-1)
        current = profile.posture({i: x[:, k] for k, i in enumerate(inputs)})
        cols = [_filled(take.posture[n]) if n in MEASURED else np.broadcast_to(current[n], x.shape[:1]) for n in names]
        try:
            chosen_frames(len(take.t), spec.rows(), held_out)
        except ValueError as e:
            out(f"cannot fit {spec.label()}: {e}")
            return 2
        clips.append(ActorClip(take.tool_pos, take.tool_quat, take.t, x, np.stack(cols, axis=-1), spec.rows()))
    nodes = None
    if table is not None:
        seen = np.concatenate([c.x[chosen_frames(len(c.t), c.rows, held_out), 0] for c in clips])
        nodes = np.round(np.linspace(seen.min(), seen.max(), table), 4)
    try:
        pf = fit_profile_to_actors(profile, names, clips, share=held_out, rounds=rounds, nodes=nodes)
    except (ValueError, np.linalg.LinAlgError) as e:
        out(f"cannot fit: {e}")
        return 1
    fit = pf.fit
    split = "; ".join(f"{Path(t.file).name} frames {h[0]}-{h[-1]} of {len(t.t)}"
                      for t, h in ((t, held_out_frames(len(t.t), held_out)) for t in takes))
    fitted = ", ".join(s.label() for s in specs)
    kind = ("function map's constants" if function is not None else
            "learned map" if table is None else f"table of {table} nodes")
    how = "" if fit.smoothing is None else f"ridge {fit.smoothing:g}, "
    out(f"Posture fit from mocap: {profile.name} ({kind}, {', '.join(inputs)} → {len(names)} outputs) from "
        f"{fit.frames_fitted} frames of {len(takes)} clip(s) ({fitted}), {how}{rounds} rounds against "
        f"the animated avatar")
    out(f"  held out by time, never fitted: {split}")
    out(f"  {'':20s} {'RMS: map against its targets':^31s}  {'avatar against the actor':^24s}")
    out(f"  {'output':15s} {'unit':4s} {'fit':>8s} {fit.cv_kind:>22s}  {'fitted':>11s} {'held-out':>11s}")
    for n in names:
        s, u = _unit(n)
        av = (f"{s * pf.avatar_fit_rms[n]:11.2f} {s * pf.avatar_held_out_rms[n]:11.2f}" if n in MEASURED
              else f"{'-':>11s} {'-':>11s}")
        out(f"  {n:15s} {u:4s} {s * fit.fit_rms[n]:8.2f} {s * fit.cv_rms[n]:22.2f}  {av}")
    dest = Path(output) if output is not None else Path(path)
    split_note = f"held out by time (never fitted): {split}; {fit.cv_kind} rms up to {max(fit.cv_rms.values()):.4g} (rad, m)"
    if table is not None:
        values = {"nodes": nodes.tolist(), **{n: np.round(fit.model.values[n], 5).tolist() for n in names}}
        prov = provenance_entry(f"table fit from mocap: {fit.frames_fitted} frames, {table} nodes, second-difference "
                                f"weight {fit.smoothing:g}, {rounds} rounds", fitted,
                                samples=fit.frames_fitted, note=split_note)
        changes = {("posture",): {"kind": "table", "inputs": list(inputs), "outputs": list(names)},
                   ("posture", "table"): values}
        return write_profile_reported(path, changes, {"posture": prov}, output, out, "the posture table")
    if function is not None:
        what = "" if part is None else f" of the part joined to the learned map ({', '.join(names)})"
        prov = provenance_entry(f"function fit{what} from mocap: {fit.frames_fitted} frames, {rounds} rounds", fitted,
                                samples=fit.frames_fitted, note=split_note)
        return _write_constants(path, fit.model, prov, output, out, "posture" if part is None else "posture_plus")
    doc = read_toml(Path(path))
    model_name = doc["posture"].get("learned", {}).get("model") or f"{profile.name}_posture.npz"
    target = Path(model_name) if Path(model_name).is_absolute() else dest.parent / model_name
    before = target.read_bytes() if target.exists() else None
    changes = {("posture",): {"kind": "learned", "inputs": list(inputs), "outputs": [*names, *authored]},
               ("posture", "learned"): {**doc["posture"].get("learned", {}), "model": model_name}}
    plus = doc["posture"].get("learned", {}).get("plus")
    if plus is not None:                          # the joined authored part, kept as it is
        changes[("posture", plus)] = doc["posture"][plus]
    prov = provenance_entry(
        f"learned fit from mocap: {fit.frames_fitted} frames, ridge {fit.smoothing:g}, {rounds} rounds",
        fitted, samples=fit.frames_fitted, note=split_note)
    try:
        save_learned_model(fit.model, target)
        written = write_profile(path, changes, {"posture": prov}, output=output)
    except (ConfigError, OSError) as e:
        if before is None:
            target.unlink(missing_ok=True)
        else:
            atomic_write_bytes(target, before)
        out(f"not written: {e}")
        return 2
    out(f"  wrote the model {target}")
    out(f"wrote the learned posture map to {written}")
    return 0


def _write_constants(path: Path, model: FunctionMap, prov: dict, output: str | None, out: Out,
                     section: str = "posture") -> int:
    """The profile with the function map's fitted constants (its expressions as they were), the
    fit recorded in [provenance.<section>]."""
    changes = {("constants",): {k: float(f"{v:.6g}") for k, v in model.constants.items()}}
    return write_profile_reported(path, changes, {section: prov}, output, out, "the fitted constants")
