"""`toolpuppet calibrate …`: the calibration procedures, guided on the terminal.

    calibrate_grip(tool, source, hand=None, grip=None)      grip point by pivoting + orientation
    calibrate_imu_mount(tool, source)                        IMU → tool rotation from static poses
    calibrate_posture(tool, examples)                        posture map fitted to example pairs
    calibrate_posture_from_bvh(tool, clips)                  learned posture map fitted to real actors
                                                             (app/calibrate_mocap.py)

Each says what to do, shows live progress, reports the residual and whether it is good enough,
then writes the profile (`app.calib_files.write_profile`: validated, atomic, with provenance).
They return a process exit code: 0 written, 1 refused (the data would give a wrong or poor
calibration; nothing written), 2 the profile, the examples or the source could not be opened.
The math is `core.calibration` and `core.calibration_fits`; the window version of the guidance comes
with the viewer.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from toolpuppet.core.calibration import (GRIP_NAMES, STATIC_POSES, CalibrationError, grip_from_guided_pose,
                                         imu_mount_from_static_poses, named_grip_quat, pivot_calibration,
                                         quat_mean, rotation_spread_deg, rpy_deg_from_quat, still_window)
from toolpuppet.core.calibration_fits import fit_posture
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.mocap_fit import authored_outputs
from toolpuppet.core.rotations import quat_angle, quat_conj, quat_from_axis_angle, quat_mul, quat_normalize
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.uri import open_source

from .calib_files import load_examples, provenance_entry, save_learned_model, write_profile_reported
from .profiles import load_profile, read_toml, resolve_profile

Out = Callable[[str], None]


# ----------------------------------------------------------------------------------------------
# sample collection


class _Stream:
    """A started source and the valid samples read from its ring so far."""

    def __init__(self, drv) -> None:
        self.drv = drv
        self.ring = RingBuffer(8192)
        self.pos = np.zeros((0, 3))
        self.quat = np.zeros((0, 4))
        self.host = np.zeros(0, dtype=np.int64)

    def __enter__(self):
        self.drv.start(self.ring)
        return self

    def __exit__(self, *exc):
        self.drv.close()

    def poll(self) -> int:
        a = self.ring.read_new_arrays()
        ok = a["valid"]
        if np.any(ok):
            self.pos = np.concatenate([self.pos, a["position"][ok]])
            self.quat = np.concatenate([self.quat, a["orientation"][ok]])
            self.host = np.concatenate([self.host, a["host_time_ns"][ok]])
        return int(np.count_nonzero(ok))

    def since(self, host_ns: int):
        k = int(np.searchsorted(self.host, host_ns))
        return self.pos[k:], self.quat[k:], self.host[k:]

    def drop_before(self, host_ns: int) -> None:
        k = int(np.searchsorted(self.host, host_ns))
        self.pos, self.quat, self.host = self.pos[k:], self.quat[k:], self.host[k:]

    def dead(self) -> bool:
        return not self.drv.running and self.drv.status().state in ("finished", "disconnected")


def _orientation_only(drv) -> bool:
    """True for sources that measure orientation only (an IMU: position comes from its pivot model)."""
    return getattr(getattr(drv, "decoder", None), "pivot", None) is not None


def _collect(stream: _Stream, seconds: float, out: Out, progress_s: float = 1.0,
             line: Callable[[np.ndarray, np.ndarray], str] | None = None):
    """All valid samples over `seconds`, with a progress line every `progress_s`."""
    t0 = time.monotonic()
    start_ns = time.monotonic_ns()
    next_line = t0 + progress_s
    while True:
        now = time.monotonic()
        stream.poll()
        if now >= next_line or now - t0 >= seconds:
            pos, quat, _ = stream.since(start_ns)
            extra = line(pos, quat) if line is not None and len(quat) > 1 else ""
            out(f"  {now - t0:4.1f} s  {len(quat):5d} samples{extra}")
            next_line += progress_s
        if now - t0 >= seconds or stream.dead():
            break
        time.sleep(0.02)
    pos, quat, _ = stream.since(start_ns)
    return pos, quat


def _wait_still(stream: _Stream, out: Out, *, window_s: float, max_rot_deg: float, max_pos_m: float | None,
                timeout_s: float, away_from: np.ndarray | None = None, min_change_deg: float = 0.0,
                convert: Callable[[np.ndarray], np.ndarray] | None = None, progress_s: float = 1.0):
    """Wait for `window_s` of still samples (rotation spread ≤ max_rot_deg, position std ≤
    max_pos_m), at least `min_change_deg` from `away_from`; returns that window's (pos, quat)."""
    t0 = time.monotonic()
    next_line = t0 + progress_s
    window_ns = int(window_s * 1e9)
    while True:
        stream.poll()
        now_ns = time.monotonic_ns()
        stream.drop_before(now_ns - 3 * window_ns)
        pos, quat, host = stream.since(now_ns - window_ns)
        q = convert(quat) if convert is not None and len(quat) else quat
        status = "no samples yet"
        if len(q) >= 5 and host[-1] - host[0] >= 0.8 * window_ns:
            rot, dpos = still_window(q, pos)
            moved = float(np.degrees(quat_angle(quat_mean(q), away_from))) if away_from is not None else 180.0
            if rot <= max_rot_deg and (max_pos_m is None or dpos <= max_pos_m) and moved >= min_change_deg:
                return pos, q
            status = (f"still turning ({rot:.1f}° spread)" if rot > max_rot_deg else
                      f"still moving ({1e3 * dpos:.1f} mm)" if max_pos_m is not None and dpos > max_pos_m else
                      f"only {moved:.0f}° from the last pose (need {min_change_deg:.0f}°)")
        now = time.monotonic()
        if now - t0 > timeout_s:
            raise CalibrationError(f"the tool was not held still for {window_s:g} s within {timeout_s:g} s "
                                   f"({status})")
        if stream.dead():
            raise CalibrationError(f"the source stopped ({stream.drv.status().line()})")
        if now >= next_line:
            out(f"  waiting: {status}")
            next_line += progress_s
        time.sleep(0.02)


def _open(source: str, profile, out: Out):
    return open_source(source, profile=profile)


def _fmt(v, scale=1.0, digits=1) -> str:
    return "[" + ", ".join(f"{scale * x:.{digits}f}" for x in np.asarray(v, float)) + "]"


# ----------------------------------------------------------------------------------------------
# grip


def calibrate_grip(tool: str, source: str, hand: str | None = None, grip: str | None = None,
                   output: str | None = None, *, seconds: float = 8.0, still_s: float = 1.0,
                   timeout_s: float = 30.0, force: bool = False, out: Out = print) -> int:
    """Calibrate one hand's grip of `tool` (a profile name or file) from `source` (a URI).

    CLI: ``toolpuppet calibrate grip --tool NAME --source URI [--hand left|right]
    [--grip guided|keep|overhand|underhand|pistol|two-handed] [--output FILE] [--seconds S]
    [--force]``. `grip` None or "guided" measures the orientation from a guided pose, "keep"
    keeps the profile's, a grip name sets it. The grip point comes from pivoting (rock the tool
    about the held grip for `seconds`); an orientation-only source (an IMU) cannot measure it, so
    there the position is kept and only the orientation is calibrated.
    """
    try:
        path = resolve_profile(tool)
        profile = load_profile(path)
    except ConfigError as e:
        out(f"cannot load tool profile {tool!r}: {e}")
        return 2
    if hand is None:
        hand = "right" if "right" in profile.grips or not profile.grips else next(iter(profile.grips))
    if hand not in ("left", "right"):
        out(f"--hand must be left or right, not {hand!r}")
        return 2
    mode = "guided" if grip in (None, "guided") else grip
    if mode not in ("guided", "keep", *GRIP_NAMES):
        out(f"--grip must be guided, keep or one of {', '.join(GRIP_NAMES)}, not {grip!r}")
        return 2
    old = profile.grips.get(hand)
    try:
        drv = _open(source, profile, out)
    except SourceError as e:
        out(str(e))
        return 2
    orientation_only = _orientation_only(drv)
    if orientation_only and mode == "keep":
        drv.close()
        out(f"{source} measures orientation only, so the grip point cannot be found by pivoting; "
            "with --grip keep there is nothing to calibrate")
        return 1
    if orientation_only and old is None:
        drv.close()
        out(f"{source} measures orientation only and the profile has no {hand} grip to keep the position of")
        return 1
    out(f"Grip calibration: {profile.name}, {hand} hand, from {drv.name}")
    position, residual, samples, pivot = (old.position if old is not None else None), None, 0, None
    try:
        with _Stream(drv) as stream:
            if not orientation_only:
                out(f"Step 1: hold the {hand} hand's grip still in one place and rock the tool about it, "
                    f"in two directions (±20° or more), for {seconds:g} s.")

                def progress(pos, quat):
                    s = rotation_spread_deg(quat)
                    return f", rocked {s[0]:.0f}° × {s[1]:.0f}° (need about 10° × 10°)"

                pos, quat = _collect(stream, seconds, out, line=progress)
                pivot = pivot_calibration(pos, quat)
                good = pivot.good_enough()
                out(f"  grip point in the tool frame {_fmt(pivot.p_tool, 1e3)} mm (held at world "
                    f"{_fmt(pivot.p_pivot, 1e3, 0)} mm)")
                out(f"  residual {1e3 * pivot.rms:.2f} mm rms ({1e3 * pivot.max_error:.1f} mm max), standard "
                    f"error {1e3 * pivot.stderr:.2f} mm, {pivot.used}/{pivot.total} samples: "
                    + ("good" if good else "NOT good enough (need ≤ 4 mm rms and ≤ 1 mm standard error: "
                       "keep the grip stiller and rock more)"))
                if not good and not force:
                    return 1
                position, residual, samples = pivot.p_tool, pivot.rms, pivot.used
            else:
                out(f"Step 1: skipped: {drv.name} measures orientation only (its position comes from the "
                    f"pivot model); the grip point is kept at {_fmt(position, 1e3)} mm")
            if mode == "keep":
                rot = old.rotation
                out("Step 2: the grip orientation is kept")
            elif mode in GRIP_NAMES:
                rot = named_grip_quat(mode, hand)
                out(f"Step 2: grip orientation set to the named grip {mode!r}")
            else:
                out(f"Step 2: now hold the tool as you work with it, with your {hand} forearm level and "
                    f"pointing forward, thumb up; keep still for {still_s:g} s.")
                _, q = _wait_still(stream, out, window_s=still_s, max_rot_deg=1.0, max_pos_m=None,
                                   timeout_s=timeout_s)
                rot, spread = grip_from_guided_pose(q)
                out(f"  held still ({spread:.1f}° spread over {len(q)} samples): good")
    except CalibrationError as e:
        out(f"refused: {e}")
        return 1
    rpy = rpy_deg_from_quat(rot)
    table = {"position": [round(float(v), 5) for v in position], "rpy_deg": [round(float(v), 2) for v in rpy]}
    method = ("pivot" if pivot is not None else "kept position") + (
        ", guided pose" if mode == "guided" else f", named grip {mode}" if mode in GRIP_NAMES else "")
    prov = provenance_entry(method, drv.name, residual=residual, samples=samples or None)
    return write_profile_reported(path, {("grip", hand): table}, {f"grip_{hand}": prov}, output, out,
                                  f"[grip.{hand}] position = {table['position']}, rpy_deg = {table['rpy_deg']}")


# ----------------------------------------------------------------------------------------------
# IMU mounting


def calibrate_imu_mount(tool: str, source: str, output: str | None = None, *,
                        poses: Sequence[str] = ("flat", "upright", "side"), still_s: float = 1.0,
                        max_still_deg: float = 1.0, min_change_deg: float = 30.0, timeout_s: float = 30.0,
                        heading: bool = True, force: bool = False, out: Out = print) -> int:
    """Find the IMU's mounting rotation on `tool` from static poses read from `source` (serial://…).

    CLI: ``toolpuppet calibrate imu-mount --tool NAME --source serial://… [--poses flat,upright,side]
    [--output FILE] [--no-heading] [--force]``. The tool is held still in each known pose in turn
    (two or three of core.calibration.STATIC_POSES); writes ``[imu] mount_rpy_deg`` and, with
    `heading`, ``heading_deg`` (the IMU reference frame's yaw, so that "pointing forward" is +X).
    """
    try:
        path = resolve_profile(tool)
        profile = load_profile(path)
    except ConfigError as e:
        out(f"cannot load tool profile {tool!r}: {e}")
        return 2
    unknown = [p for p in poses if p not in STATIC_POSES]
    if unknown or not 2 <= len(poses) <= 3:
        out(f"--poses: two or three of {', '.join(STATIC_POSES)}, not {', '.join(poses)}")
        return 2
    try:
        drv = _open(source, profile, out)
    except SourceError as e:
        out(str(e))
        return 2
    if not _orientation_only(drv):
        drv.close()
        out(f"{drv.name} is not an IMU source: imu-mount needs serial://… (a tracked pose has no mounting)")
        return 2
    pm = drv.decoder.pivot
    q_head = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(pm.heading_deg))

    def raw_imu(q_tool: np.ndarray) -> np.ndarray:
        # Undo the driver's pivot model: q_tool = q_h ⊗ q_imu ⊗ q_mount*  ⇒  q_imu = q_h* ⊗ q_tool ⊗ q_mount
        return quat_normalize(quat_mul(quat_mul(quat_conj(q_head), q_tool), pm.mount_quat))

    out(f"IMU mounting: {profile.name}, from {drv.name}; {len(poses)} static poses")
    readings, samples, last = [], 0, None
    try:
        with _Stream(drv) as stream:
            for k, name in enumerate(poses):
                out(f"Pose {k + 1}/{len(poses)}: {STATIC_POSES[name][1]}; keep it still for {still_s:g} s.")
                _, q = _wait_still(stream, out, window_s=still_s, max_rot_deg=max_still_deg, max_pos_m=None,
                                   timeout_s=timeout_s, away_from=last, min_change_deg=min_change_deg if k else 0.0,
                                   convert=raw_imu)
                last = quat_mean(q)
                readings.append(q)
                samples += len(q)
                out(f"  got it: {len(q)} samples, {rotation_spread_deg(q)[0]:.2f}° spread")
        res = imu_mount_from_static_poses(readings, np.array([STATIC_POSES[p][0] for p in poses]))
    except CalibrationError as e:
        out(f"refused: {e}")
        return 1
    good = res.good_enough() and (not heading or res.heading_spread_deg <= 3.0)
    out(f"  mounting rpy {_fmt(res.mount_rpy_deg, 1, 2)} deg, heading {res.heading_deg:.1f} deg")
    out(f"  residual {res.residual_deg:.2f}° rms over the poses' gravity directions (poses "
        f"{res.separation_deg:.0f}° apart), heading agreement ±{res.heading_spread_deg:.1f}°: "
        + ("good" if good else "NOT good enough (need ≤ 1° residual, ±3° heading): hold each pose "
           "as described and still"))
    if not good and not force:
        return 1
    imu = dict(read_toml(Path(path)).get("imu", {}))
    imu["mount_rpy_deg"] = [round(float(v), 3) for v in res.mount_rpy_deg]
    if heading:
        imu["heading_deg"] = round(res.heading_deg, 3)
    prov = provenance_entry(f"static poses {', '.join(poses)}", drv.name, residual_deg=res.residual_deg,
                            samples=samples)
    return write_profile_reported(path, {("imu",): imu}, {"imu": prov}, output, out,
                                  f"[imu] mount_rpy_deg = {imu['mount_rpy_deg']}"
                                  + (f", heading_deg = {imu['heading_deg']}" if heading else ""))


# ----------------------------------------------------------------------------------------------
# posture


def calibrate_posture(tool: str, examples: str, output: str | None = None, *, nodes: str = "examples",
                      kernel: str = "thin_plate", smoothing: float = 0.0, tolerance: float = 0.02,
                      force: bool = False, out: Out = print) -> int:
    """Fit `tool`'s posture map (its own kind: table, function or learned) to the example pairs
    in `examples` and write it.

    CLI: ``toolpuppet calibrate posture --tool NAME --from EXAMPLES.toml [--output FILE]
    [--nodes examples|keep] [--kernel thin_plate|cubic|linear|gaussian] [--smoothing L] [--force]``.
    Table: node values by least squares, nodes at the examples (or the profile's, `nodes="keep"`);
    function: the constants its expressions use, by least squares; learned: the model refitted and
    saved beside the profile, or where the model is joined with an authored table or function
    (``posture.learned.plus``, e.g. the hammer's), that part, the model fitted from mocap kept.
    Refused (1) if the fit misses an example by more than `tolerance`.
    """
    try:
        path = resolve_profile(tool)
        profile = load_profile(path)
        ex = load_examples(examples)
    except ConfigError as e:
        out(f"cannot load: {e}")
        return 2
    doc = read_toml(Path(path))
    posture = doc["posture"]
    kind = posture["kind"]
    inputs = tuple(profile.posture.inputs)
    declared = posture.get("outputs")
    authored = authored_outputs(profile)
    if authored:            # a learned model joined with an authored part: the examples fit that part
        kind, declared = posture["learned"]["plus"], authored

    def refuse(key, reason):
        out(f"cannot fit: {ConfigError(key, reason, file=ex.file)}")
        return 2

    if ex.tool is not None and ex.tool != profile.name:
        return refuse("tool", f"the examples are for {ex.tool!r}, not {profile.name!r}")
    if set(ex.inputs) != set(inputs):
        return refuse("inputs", f"are {', '.join(ex.inputs)} but the {profile.name} posture map reads "
                      f"{', '.join(inputs)}")
    X = ex.X[:, [ex.inputs.index(n) for n in inputs]]
    outputs = ex.outputs
    for half in (profile.upper.param, profile.lower.param):
        if kind != "function" and half is not None and half not in outputs:
            return refuse("outputs", f"must include {half!r} (the profile blends by it)")
    if kind == "function":
        missing = [o for o in outputs if o not in posture["function"]]
        if missing:
            return refuse("outputs", f"{missing[0]!r} has no expression in [posture.function]")
    if declared is not None and kind != "function" and set(declared) != set(outputs):
        what = (f"the model joined to [posture.{kind}] is fitted from mocap (--from-bvh), the table gives"
                if authored else "the profile's posture.outputs lists")
        return refuse("outputs", f"are {', '.join(outputs)} but {what} {', '.join(declared)}")
    keep_nodes = None
    if kind == "table" and (nodes == "keep" or len(inputs) == 2):
        raw = posture["table"]["nodes"]
        keep_nodes = raw if len(inputs) == 2 else [raw]
    out(f"Posture fit: {profile.name} ({kind} map, {', '.join(inputs)} → {', '.join(outputs)}) from "
        f"{len(X)} examples in {ex.file}")
    try:
        fit = fit_posture(kind, inputs, outputs, X, ex.Y, nodes=keep_nodes,
                          expressions=posture.get("function"), constants=profile.constants,
                          kernel=kernel, smoothing=smoothing)
    except (ValueError, np.linalg.LinAlgError) as e:
        out(f"cannot fit: {e}")
        return 1
    out(f"  {'output':12s} {'rms':>8s} {'max':>8s} {'leave-one-out rms':>18s}")
    for o in outputs:
        out(f"  {o:12s} {fit.rms[o]:8.4f} {fit.max_error[o]:8.4f} {fit.loo_rms[o]:18.4f}")
    for note in fit.notes:
        out(f"  note: {note}")
    good = fit.worst <= tolerance
    out("  fit: " + ("good" if good else f"NOT good enough (misses an example by {fit.worst:.3f} > "
                     f"{tolerance:g}; the map's form may not suit these examples)"))
    if not good and not force:
        return 1
    dest = Path(output) if output is not None else Path(path)
    changes = {}
    if kind == "table":
        nodes_out = [a.tolist() for a in fit.table["nodes"]]
        table = {"nodes": nodes_out[0] if len(inputs) == 1 else nodes_out}
        table.update({o: np.round(v, 6).tolist() for o, v in fit.table["values"].items()})
        changes[("posture", "table")] = table
    elif kind == "function":
        changes[("constants",)] = {k: float(f"{v:.8g}") for k, v in fit.constants.items()}
    else:
        model_path = posture["learned"]["model"]
        target = Path(model_path) if Path(model_path).is_absolute() else dest.parent / model_path
        try:
            save_learned_model(fit.model, target)
        except (ConfigError, OSError) as e:
            out(f"not written: {e}")
            return 2
        out(f"  wrote the model {target}")
    loo = max((v for v in fit.loo_rms.values() if np.isfinite(v)), default=float("nan"))
    prov = provenance_entry(f"{kind} fit from {len(X)} examples", ex.file, residual=fit.worst, samples=len(X),
                            note=f"leave-one-out rms {loo:.4g}" if np.isfinite(loo) else None)
    return write_profile_reported(path, changes, {"posture": prov}, output, out, f"the {kind} posture map")
