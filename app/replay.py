"""`toolpuppet replay SESSION`: a recorded session through the same drivers and core, then exports,
a quality report, VMC streaming or a video.

    toolpuppet replay replay_logs/serial_hammer --export out.bvh --export out.glb --report rep/

Pipeline (deterministic: the same session and options give byte-identical exports):

1. The session's raw input is decoded by the same parser a live run uses (`replay://…?speed=max`,
   drivers/session_replay.py): samples with their recorded host receive times.
2. The samples are resampled onto a uniform frame grid at the session's rate (the median sample
   interval, rounded to whole Hz, unless `--rate` says otherwise): t_k = k / rate seconds from the
   first sample (`t` of the exports is seconds from the session's start, i.e. its first sample).
   Positions are interpolated linearly and orientations by slerp between the valid samples
   around t_k, as the live loop's ring buffer does. A frame whose valid neighbours are more
   than `max(0.1 s, 3 frames)` apart (dropouts, rejected packets) is marked invalid, and the core
   holds the last valid pose there.
3. `--from/--to` (seconds from the session's start) select the frames; the core's Animator runs
   over them in fixed chunks (a progress bar on a terminal for long sessions).
4. Exports by extension (`.bvh`, `.glb`, `.csv`, `.npz`), `--report DIR`, `--vmc HOST:PORT`
   (streamed at `--speed` × real time, or `--fast`), `--video out.mp4`.

Exports are computed offline, as fast as possible, whatever `--speed` says; speed only paces what
is streamed over VMC or shown.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolpuppet.core.errors import ToolpuppetError
from toolpuppet.core.rotations import quat_normalize, quat_slerp

EXPORT_KINDS = (".bvh", ".glb", ".vrma", ".csv", ".npz")
CHUNK = 500                       # frames per Animator call (fixed: part of what makes replays repeatable)


# --- progress -----------------------------------------------------------------------------------
class Progress:
    """A one-line text progress bar on `stream` (stderr), shown only where it helps: a terminal and
    at least `min_total` steps, unless `enabled` forces it on or off."""

    def __init__(self, total: int, label: str, *, stream=None, enabled: bool | None = None,
                 min_total: int = 2000, width: int = 30) -> None:
        self.total, self.label, self.width = max(1, int(total)), label, width
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = total >= min_total and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.enabled = enabled
        self.done = 0
        self._last = 0.0
        self._t0 = time.monotonic()

    def update(self, n: int) -> None:
        self.done = min(self.total, self.done + n)
        now = time.monotonic()
        if self.enabled and (now - self._last >= 0.1 or self.done == self.total):
            self._last = now
            k = int(self.width * self.done / self.total)
            rate = self.done / max(now - self._t0, 1e-9)
            self.stream.write(f"\r{self.label} [{'#' * k}{'.' * (self.width - k)}] {100 * self.done // self.total:3d}% "
                              f"{self.done}/{self.total} frames, {rate:,.0f}/s")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


# --- session → frames -----------------------------------------------------------------------------
@dataclass
class SessionFrames:
    """A session resampled to a uniform frame grid (core world frame)."""

    directory: str
    manifest: dict
    rate: float                      # frames per second
    t: np.ndarray                    # (N,) seconds from the session's start (its first sample)
    tool_pos: np.ndarray             # (N, 3)
    tool_quat: np.ndarray            # (N, 4) x y z w
    valid: np.ndarray                # (N,) bool
    samples: int = 0                 # samples the parser produced
    invalid_samples: int = 0         # of which flagged invalid by the source
    parser_errors: int = 0           # checksum failures, rejected records … the driver survived
    device_drops: int = 0            # samples lost: device counter gaps, or gaps in the sample times
    truncated_at: int | None = None  # byte offset where a cut-short stream ends
    stream: dict = field(default_factory=dict)
    truncated_file: str | None = None  # which stream file was cut short

    def __len__(self) -> int:
        return len(self.t)


def estimate_rate(host_s: np.ndarray) -> float:
    """The session's frame rate: 1 / the median positive sample interval, rounded to whole Hz."""
    d = np.diff(np.asarray(host_s, float))
    d = d[d > 1e-6]
    if d.size == 0:
        raise ToolpuppetError("the session has fewer than two samples at distinct times; nothing to replay")
    return float(max(1, round(1.0 / float(np.median(d)))))


def resample(host_s: np.ndarray, pos: np.ndarray, quat: np.ndarray, ok: np.ndarray, rate: float,
             max_gap_s: float | None = None):
    """Uniform frames (t, pos, quat, valid) at `rate` from samples at host times `host_s`.

    t_k = k / rate from the first sample. Between the valid samples a, b bracketing t_k:
    p = p_a + u (p_b − p_a), q = slerp(q_a, q_b, u), u = (t_k − t_a)/(t_b − t_a). Valid when
    t_b − t_a ≤ max_gap_s (default max(0.1 s, 3/rate)) or a sample lies within half a frame;
    before the first / after the last valid sample the nearest one is held.
    """
    host_s = np.asarray(host_s, float)
    if max_gap_s is None:
        max_gap_s = max(0.1, 3.0 / rate)
    t0 = host_s[0]
    n = int(math.floor((host_s[-1] - t0) * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    okm = np.asarray(ok, bool) & np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
    if not okm.any():
        return t, np.zeros((n, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), np.zeros(n, bool)
    ts, ps, qs = host_s[okm] - t0, pos[okm], quat_normalize(quat[okm])
    k = np.searchsorted(ts, t, side="right")            # ts[k-1] <= t < ts[k]
    a = np.clip(k - 1, 0, len(ts) - 1)
    b = np.clip(k, 0, len(ts) - 1)
    span = ts[b] - ts[a]
    u = np.where(span > 0, (t - ts[a]) / np.where(span > 0, span, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    p = ps[a] + u[:, None] * (ps[b] - ps[a])
    q = quat_slerp(qs[a], qs[b], u)
    inside = (k > 0) & (k < len(ts))
    near = np.minimum(np.abs(t - ts[a]), np.abs(ts[b] - t)) <= 0.5 / rate
    valid = (inside & (span <= max_gap_s)) | near
    return t, p, q, valid


def load_session(directory: str | os.PathLike, *, rate: float | None = None) -> SessionFrames:
    """Decode a recorded session through its driver's parser and resample it to frames.

    The stream and its decoder are chosen by kind exactly as `replay://DIR` chooses them
    (drivers.session_replay.REPLAY_KINDS: serial bytes, CAN frames, OAK frames/detections, samples)."""
    from toolpuppet.drivers.base import SourceError
    from toolpuppet.drivers.session import SessionTruncatedWarning
    from toolpuppet.drivers.session_replay import ReplaySource

    src = ReplaySource(str(directory), speed=math.inf)
    try:
        src.open()
    except SourceError as e:
        raise ToolpuppetError(str(e)) from None
    samples = []
    src.on_sample = samples.append
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SessionTruncatedWarning)
        try:
            src._run(threading.Event())
        except Exception as e:              # damage in the middle of a stream: SessionError
            raise ToolpuppetError(str(e)) from None
    status = src.status()
    src.close()
    if len(samples) < 2:
        raise ToolpuppetError(f"{directory}: the session holds {len(samples)} samples; nothing to replay")
    host = np.array([s.host_time_ns for s in samples], np.int64)
    host_s = (host - host[0]) * 1e-9
    pos = np.array([s.position for s in samples], float)
    quat = np.array([s.orientation for s in samples], float)
    ok = np.array([s.valid for s in samples], bool)
    r = float(rate) if rate else estimate_rate(host_s)
    t, p, q, valid = resample(host_s, pos, quat, ok, r)
    det = status.detail
    parser_errors = status.errors + int(det.get("checksum_errors", 0)) + int(det.get("rejected", 0))
    # Samples missing from the stream: each interval of k frame periods (k ≥ 2) lost k − 1 samples.
    gaps = np.round(np.diff(host_s) * r)
    missing = int(np.sum(np.maximum(gaps - 1, 0)[gaps >= 2]))
    return SessionFrames(str(directory), src.manifest or {}, r, t, p, q, valid, len(samples), int((~ok).sum()),
                         parser_errors, max(status.device_drops, missing),
                         src.truncated.offset if src.truncated is not None else None, dict(src.stream),
                         src.truncated.path if src.truncated is not None else None)


# --- frames → poses -------------------------------------------------------------------------------
@dataclass
class Replay:
    frames: SessionFrames
    tool: str
    profile: object
    t: np.ndarray                     # frame times of the selected range
    pose: object                      # core BodyPose
    notes: list[str] = field(default_factory=list)

    @property
    def rate(self) -> float:
        return self.frames.rate


def _select(frames: SessionFrames, t_from: float | None, t_to: float | None) -> np.ndarray:
    lo = -math.inf if t_from is None else t_from
    hi = math.inf if t_to is None else t_to
    if hi < lo:
        raise ToolpuppetError(f"--to {t_to:g} is before --from {t_from:g}")
    sel = np.flatnonzero((frames.t >= lo - 1e-9) & (frames.t <= hi + 1e-9))
    if sel.size == 0:
        raise ToolpuppetError(f"no frames between {lo:g} s and {hi:g} s (the session lasts {frames.t[-1]:.2f} s)")
    return sel


def animate(animator, tool_pos, tool_quat, t, valid, progress: Progress | None = None):
    """Run `animator` over the frames in CHUNK-frame calls (state carried across), one BodyPose.

    The per-frame arrays of each chunk are copied into arrays allocated once for all N frames as
    the chunk comes back (then dropped), so the whole clip is never held twice."""
    from toolpuppet.core.animator import BodyPose

    n = len(t)
    pose, small = None, []
    for s in range(0, n, CHUNK):
        e = min(n, s + CHUNK)
        p = animator.animate(tool_pos[s:e], tool_quat[s:e], t[s:e], valid=valid[s:e])
        if progress is not None:
            progress.update(e - s)
        if n <= CHUNK:
            return p
        if pose is None:
            big = lambda a: np.empty((n,) + a.shape[1:], a.dtype)  # noqa: E731
            pose = BodyPose(p.skeleton, big(p.positions), big(p.world_matrices), big(p.local_matrices),
                            big(p.tool_pos), big(p.tool_quat), big(p.contact), big(p.valid))
            for side, (hp, hr) in p.hand_targets.items():
                pose.hand_targets[side] = (big(hp), big(hr))
        for attr in ("positions", "world_matrices", "local_matrices", "tool_pos", "tool_quat", "contact", "valid"):
            getattr(pose, attr)[s:e] = getattr(p, attr)
        for side, (hp, hr) in p.hand_targets.items():
            pose.hand_targets[side][0][s:e] = hp
            pose.hand_targets[side][1][s:e] = hr
        small.append((e - s, {attr: dict(getattr(p, attr)) for attr in
                              ("blend", "posture", "arm_q", "hand_pos_err", "hand_rot_err", "reachable", "ik_weight")}))
        del p
    if pose is None:                       # no frames: what one call on the empty batch gives
        return animator.animate(tool_pos, tool_quat, t, valid=valid)
    first = small[0][1]
    for attr, keys in first.items():
        d = getattr(pose, attr)
        for k in keys:
            d[k] = np.concatenate([np.broadcast_to(m[attr][k], (size,) + np.shape(m[attr][k])[1:])
                                   for size, m in small], axis=0)[:n]
    return pose


def recorded_avatar(manifest: dict, notes: list[str]) -> str | None:
    """The avatar file the session was recorded on (its manifest's `avatar`), if it is still there
    with the same sha256; else None (our own avatar) and a warning appended to `notes`."""
    entry = manifest.get("avatar")
    if not entry:
        return None
    from toolpuppet.drivers.session import file_sha256

    path, want = entry["path"], entry["sha256"]
    try:
        got = file_sha256(path)
    except OSError as e:
        why = f"cannot be read ({e.strerror or e}); recorded sha256 {want}"
    else:
        if got == want:
            return path
        why = f"has changed (sha256 {got}, recorded {want})"
    notes.append(f"warning: the session's avatar {path} {why}; replaying on the built-in avatar "
                 "(give --avatar FILE to choose one)")
    return None


def replay_session(directory: str | os.PathLike, tool: str | None = None, *, t_from: float | None = None,
                   t_to: float | None = None, rate: float | None = None, progress: bool | None = None,
                   stream=None, avatar: str | None = None) -> Replay:
    """Decode, resample and animate a session with blend+IK (the core Animator), on `avatar`'s
    skeleton when given (a .vrm/.glb/.gltf/.toml file), else on the avatar it was recorded on."""
    from toolpuppet.core.animator import Animator

    from .profiles import load_profile, resolve_profile

    frames = load_session(directory, rate=rate)
    notes = []
    name = tool or frames.manifest.get("tool")
    if not name:
        raise ToolpuppetError(f"{directory}: the session names no tool; give one with --tool")
    if avatar is None:
        avatar = recorded_avatar(frames.manifest, notes)
    profile = load_profile(name, avatar=avatar)
    snap = (frames.manifest.get("calibration") or {}).get("profile_toml")
    if tool is None and snap:
        try:
            if resolve_profile(name).read_text(encoding="utf-8") != snap:
                notes.append(f"the {name!r} profile has changed since the session was recorded; "
                             "replaying with the current one")
        except OSError:
            pass
    sel = _select(frames, t_from, t_to)
    bar = Progress(len(sel), "animate", stream=stream, enabled=progress)
    animator = Animator(profile)
    pose = animate(animator, frames.tool_pos[sel], frames.tool_quat[sel], frames.t[sel], frames.valid[sel], bar)
    bar.close()
    if animator.posture_note():
        notes.append(animator.posture_note())
    return Replay(frames, name, profile, frames.t[sel], pose, notes)


def baseline_pose(rep: Replay, *, progress: bool | None = None, stream=None):
    """The IK-only baseline over the same frames (for the report)."""
    from toolpuppet.core.baseline import IKOnlyAnimator

    sel = np.searchsorted(rep.frames.t, rep.t)
    bar = Progress(len(sel), "IK-only baseline", stream=stream, enabled=progress)
    f = rep.frames
    pose = animate(IKOnlyAnimator(rep.profile), f.tool_pos[sel], f.tool_quat[sel], f.t[sel], f.valid[sel], bar)
    bar.close()
    return pose


# --- outputs --------------------------------------------------------------------------------------
def export(rep: Replay, path: str | os.PathLike, *, bvh_units: str = "m") -> str:
    """Write one export, the format chosen by the file's extension; returns a line for the user."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in EXPORT_KINDS:
        raise ToolpuppetError(f"--export {path}: unknown extension {path.suffix or '(none)'!r}; "
                              f"exports are {', '.join(EXPORT_KINDS)}")
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    pose = rep.pose
    avatar = rep.profile.extras.get("avatar")       # a loaded avatar (--avatar): its own rig
    on = f", on {avatar.name}'s rig" if avatar is not None else ""
    if ext == ".bvh":
        from .export_bvh import write_bvh
        write_bvh(path, pose if avatar is None else _avatar_motion(avatar, pose), rep.rate, units=bvh_units)
        what = f"BVH, {len(pose)} frames at {rep.rate:g} Hz, Y up, facing +Z, {bvh_units}{on}"
    elif ext == ".glb":
        try:
            from .export_avatar_glb import write_avatar_glb
            from .export_gltf import write_glb
        except ImportError:
            raise ToolpuppetError("glTF export needs pygltflib: pip install 'pygltflib>=1.16'") from None
        if avatar is None:
            write_glb(path, pose, rep.t, rep.profile.tool)
            what = f"glTF binary and VRM 1.0, skinned avatar + tool, {len(pose)} keys"
        else:
            write_avatar_glb(path, avatar, pose, rep.t, rep.profile.tool)
            what = f"glTF binary, {avatar.name}'s own model animated + tool, {len(pose)} keys"
    elif ext == ".vrma":
        try:
            from .export_vrma import write_vrma
        except ImportError:
            raise ToolpuppetError("VRM Animation export needs pygltflib: pip install 'pygltflib>=1.16'") from None
        write_vrma(path, pose if avatar is None else _avatar_motion(avatar, pose), rep.t)
        what = f"VRM Animation, humanoid bones + hips, {len(pose)} keys{on}"
    elif ext == ".csv":
        from .export_table import write_csv
        write_csv(path, pose, rep.t)
        what = f"CSV, {len(pose)} rows"
    else:
        from .export_table import write_npz
        write_npz(path, pose, rep.t)
        what = f"NPZ, {len(pose)} frames"
    return f"wrote {path} ({what})"


def _avatar_motion(avatar, pose):
    from .avatar_motion import avatar_motion
    return avatar_motion(avatar, pose)


def stream_vmc(rep: Replay, target: str, *, speed: float = 1.0, out=print, sender=None) -> int:
    """Send every frame over VMC, paced at `speed` × real time (inf: as fast as possible)."""
    from .vmc import VmcSender, parse_hostport

    host, port = parse_hostport(target)
    own = sender is None
    sender = sender or VmcSender(host, port, avatar=rep.profile.extras.get("avatar"))
    out(f"streaming VMC to {host}:{port} at {'max' if math.isinf(speed) else f'{speed:g}x'} speed")
    start = time.monotonic()
    try:
        for i in range(len(rep.pose)):
            if not math.isinf(speed):
                due = start + (rep.t[i] - rep.t[0]) / speed
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            sender.send_frame(rep.pose, i, float(rep.t[i]))
    finally:
        if own:
            sender.close()
    return sender.sent


def check_video_tools() -> str:
    """The ffmpeg executable, or a ToolpuppetError saying what is missing for --video."""
    ffmpeg = shutil.which("ffmpeg")
    try:
        from .viewer import SceneRenderer  # noqa: F401
    except Exception as e:
        raise ToolpuppetError(f"--video needs the viewer's headless renderer (toolpuppet.app.viewer), "
                              f"which cannot be loaded here: {type(e).__name__}: {e}") from None
    if ffmpeg is None:
        raise ToolpuppetError("--video needs ffmpeg on the PATH (Debian: apt-get install ffmpeg); "
                              "the exports and the report work without it")
    return ffmpeg


def render_video(rep: Replay, path: str | os.PathLike, ffmpeg: str, *, width: int = 640, height: int = 480,
                 progress: bool | None = None, out=print) -> str:
    """Render every frame headless and pipe it to ffmpeg (H.264, yuv420p) at the session's rate."""
    import subprocess

    from .viewer import SceneFrame, SceneRenderer

    try:
        renderer = SceneRenderer.headless((width, height))
        renderer.set_profile(rep.profile)
    except Exception as e:
        raise ToolpuppetError(f"--video: the headless renderer could not start: {type(e).__name__}: {e}") from None
    cmd = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
           "-r", f"{rep.rate:g}", "-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
    bar = Progress(len(rep.pose), "video", enabled=progress)
    try:
        for i in range(len(rep.pose)):
            img = renderer.render_image(SceneFrame(rep.pose, i, work_target=rep.profile.work_target))
            proc.stdin.write(np.ascontiguousarray(np.asarray(img)[..., :3], np.uint8).tobytes())
            bar.update(1)
    finally:
        bar.close()
        proc.stdin.close()
        rc = proc.wait()
    if rc != 0:
        raise ToolpuppetError(f"--video: ffmpeg exited with status {rc}")
    return f"wrote {path} ({len(rep.pose)} frames at {rep.rate:g} Hz)"


def run_replay(session: str, *, tool: str | None = None, speed: float = 1.0, fast: bool = False,
               headless: bool = False, t_from: float | None = None, t_to: float | None = None,
               exports: list[str] | None = None, vmc: str | None = None, report: str | None = None,
               video: str | None = None, rate: float | None = None, bvh_units: str = "m",
               progress: bool | None = None, out=print, avatar: str | None = None) -> int:
    """The `toolpuppet replay` command; returns the exit code (errors raise ToolpuppetError)."""
    exports = list(exports or [])
    for p in exports:
        if Path(p).suffix.lower() not in EXPORT_KINDS:
            raise ToolpuppetError(f"--export {p}: unknown extension; exports are {', '.join(EXPORT_KINDS)}")
    if not (speed > 0):
        raise ToolpuppetError(f"--speed must be > 0, not {speed:g}")
    if vmc is not None:
        from .vmc import parse_hostport
        parse_hostport(vmc)
    ffmpeg = check_video_tools() if video else None
    if report:
        from .report import check_report_tools
        for line in check_report_tools():
            out(line)
    t0 = time.perf_counter()
    rep = replay_session(session, tool, t_from=t_from, t_to=t_to, rate=rate, progress=progress, avatar=avatar)
    f = rep.frames
    for note in rep.notes:
        out(note if note.startswith("warning: ") else f"note: {note}")
    out(f"replay {session}: {rep.tool}, {f.samples} samples ({f.invalid_samples} invalid, {f.device_drops} missing, "
        f"{f.parser_errors} parser errors), {len(rep.pose)} frames at {rep.rate:g} Hz ({int((~rep.pose.valid).sum())} held), "
        f"{rep.t[0]:.2f}–{rep.t[-1]:.2f} s, animated in {time.perf_counter() - t0:.2f} s"
        + (f"; {f.truncated_file} cut short at byte offset {f.truncated_at}, replayed up to the cut"
           if f.truncated_at is not None else ""))
    err = max(float(np.max(v)) for v in rep.pose.hand_pos_err.values())
    out(f"hand position error max {err * 1e3:.2f} mm")
    for p in exports:
        out(export(rep, p, bvh_units=bvh_units))
    if report:
        from .report import write_report
        for line in write_report(report, rep, baseline_pose(rep, progress=progress)):
            out(line)
    if video:
        out(render_video(rep, video, ffmpeg, progress=progress, out=out))
    if not headless and not exports and not report and not video and vmc is None:
        out("the replay window comes with the viewer's window mode, which `replay` does not drive yet; "
            "replayed headless (use --export, --report, --vmc or --video for outputs)")
    if vmc is not None:
        n = stream_vmc(rep, vmc, speed=math.inf if fast else speed, out=out)
        out(f"sent {n} VMC frames")
    return 0
