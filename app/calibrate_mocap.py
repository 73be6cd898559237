"""`toolpuppet calibrate posture --from-bvh`: a profile's learned posture map fitted to real actors.

The clips are imported for the profile (app.mocap), fitted and refined against the animated avatar
(core.mocap_fit) with each clip's last frames held out, and the model and the profile written like
every calibration (app.calib_files: atomic, validated, with provenance).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from toolpuppet.core.bvh import BvhError
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.mocap_fit import (HELD_OUT_SHARE, MEASURED, ActorClip, authored_outputs, fit_frames,
                                       fit_profile_to_actors, held_out_frames)
from toolpuppet.core.posture_measure import ANGLES, MEASURES
from toolpuppet.core.posture_offsets import VOCABULARY

from .calib_files import atomic_write_bytes, provenance_entry, save_learned_model, write_profile
from .calibrate import Out
from .mocap import import_mocap
from .profiles import load_profile, read_toml, resolve_profile


def _unit(name: str) -> tuple[float, str]:
    """How a posture name prints: degrees, millimetres, percent, or as it is (a blend parameter)."""
    if name in ANGLES:
        return float(np.degrees(1.0)), "deg"
    if name in MEASURES:
        return 1000.0, "mm"
    return (100.0, "%") if name == "head_follow" else (1.0, "")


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
    """Fit `tool`'s learned posture map (blend parameters → the posture vocabulary) to real actors.

    CLI: ``toolpuppet calibrate posture --tool NAME --from-bvh A.bvh B.bvh … [--outputs a,b]
    [--held-out 0.3] [--output FILE]``. Each clip is imported for the profile (app.mocap); its last
    `held_out` share of frames is never fitted on (core.mocap_fit) and the split is written in the
    provenance note. Outputs: the vocabulary the animator applies (core.posture_offsets) as the
    actor measures it, plus the profile's two blend parameters (the actor's measure where the name
    is one, e.g. the bat's `twist`; else the profile's current map, so the halves blend as before),
    refined `rounds` times against the animated avatar (core.mocap_fit.fit_profile_to_actors).
    The model (.npz, never pickle) and the profile are written atomically; a failed profile write
    leaves the model as it was. `table` (``--table N``): a table of N nodes spread evenly over the
    fitted frames' range of the profile's one input instead (core.mocap_fit.fit_table), written
    into the profile's [posture.table].
    """
    try:
        path = resolve_profile(tool)
        profile = load_profile(path)
        takes = [import_mocap(c, profile) for c in clips]
    except (ConfigError, BvhError) as e:
        out(f"cannot load: {e}")
        return 2
    inputs = tuple(profile.posture.inputs)
    authored = authored_outputs(profile)          # a joined table's, which no fit changes
    if table is not None and (len(inputs) != 1 or authored):
        out(f"cannot fit: --table fits the whole map of a profile of one blend input ({profile.name}: "
            f"{', '.join(inputs)}{', joined with an authored part' if authored else ''})")
        return 2
    halves = tuple(h for h in (profile.upper.param, profile.lower.param) if h is not None and h not in authored)
    measured = [v for v in VOCABULARY if all(v in t.posture and np.isfinite(t.posture[v]).any() for t in takes)]
    vocab = tuple(outputs) if outputs else tuple(v for v in measured if v not in authored)
    unknown = [v for v in vocab if v not in MEASURED]
    if unknown:
        out(f"cannot fit: --outputs {unknown[0]!r} is not a measured posture name ({', '.join(MEASURED)})")
        return 2
    fixed = [v for v in vocab if v in authored]
    if fixed:
        out(f"cannot fit: --outputs {fixed[0]!r} is authored in the profile (posture.learned.plus), not fitted")
        return 2
    missing = [v for v in vocab if v not in measured]
    if missing:
        out(f"cannot fit: {missing[0]!r} is not measured on every clip (a clip without a head joint has no "
            f"head_follow)")
        return 2
    names = vocab + tuple(h for h in halves if h not in vocab)
    clips = []
    for take in takes:
        x = np.stack([np.asarray(take.blend[i], float) for i in inputs], axis=-1)
        current = profile.posture({i: x[:, k] for k, i in enumerate(inputs)})
        cols = [_filled(take.posture[n]) if n in MEASURED else np.broadcast_to(current[n], x.shape[:1]) for n in names]
        clips.append(ActorClip(take.tool_pos, take.tool_quat, take.t, x, np.stack(cols, axis=-1)))
    nodes = None
    if table is not None:
        seen = np.concatenate([c.x[fit_frames(len(c.t), held_out), 0] for c in clips])
        nodes = np.round(np.linspace(seen.min(), seen.max(), table), 4)
    try:
        pf = fit_profile_to_actors(profile, names, clips, share=held_out, rounds=rounds, nodes=nodes)
    except (ValueError, np.linalg.LinAlgError) as e:
        out(f"cannot fit: {e}")
        return 1
    fit = pf.fit
    split = "; ".join(f"{Path(t.file).name} frames {h[0]}-{h[-1]} of {len(t.t)}"
                      for t, h in ((t, held_out_frames(len(t.t), held_out)) for t in takes))
    kind = "learned map" if table is None else f"table of {table} nodes"
    out(f"Posture fit from mocap: {profile.name} ({kind}, {', '.join(inputs)} → {len(names)} outputs) from "
        f"{fit.frames_fitted} frames of {len(takes)} clip(s), ridge {fit.smoothing:g}, {rounds} rounds against "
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
                                f"weight {fit.smoothing:g}, {rounds} rounds", ", ".join(Path(t.file).name for t in takes),
                                samples=fit.frames_fitted, note=split_note)
        try:
            written = write_profile(path, {("posture",): {"kind": "table", "inputs": list(inputs), "outputs": list(names)},
                                           ("posture", "table"): values}, {"posture": prov}, output=output)
        except (ConfigError, OSError) as e:
            out(f"not written: {e}")
            return 2
        out(f"wrote the posture table to {written}")
        return 0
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
        ", ".join(Path(t.file).name for t in takes), samples=fit.frames_fitted, note=split_note)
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
