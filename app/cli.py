"""`toolpuppet` command line: one subcommand per job, each a thin layer over core/drivers/app."""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from typing import Callable, Sequence

from toolpuppet.core.errors import ToolpuppetError

from .cli_args import (BAUD, FRACTION, HELD_OUT, RATE_HZ, SECONDS, SEED, SPEED, TIME_POINT, add_avatar_flag,
                       add_output_flags, add_view_flags, delay_pair, number, output_dir, output_file, setup_baud,
                       vmc_target)
from .output_paths import check_output_file

QUALITY_MAX_FRAMES = 200_000
"""Most frames `quality` animates in one run (--seconds × --fps; an hour at 55 Hz), ~1 GB at most."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (usage is behind --help)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _cmd_quality(args: argparse.Namespace) -> int:
    from toolpuppet.core.metrics import format_table
    from toolpuppet.core.motions import MOTIONS
    from toolpuppet.core.quality import compare

    from .profiles import load_profile, profile_names

    tools = [args.tool] if args.tool else profile_names()
    if args.motion and args.motion not in MOTIONS:
        raise ToolpuppetError(f"unknown motion {args.motion!r}; built-in motions are {', '.join(MOTIONS)}")
    for tool in tools:
        profile = load_profile(tool, avatar=getattr(args, "avatar", None))
        name = args.motion or _first_motion(profile)
        seconds = args.seconds if args.seconds is not None else MOTIONS[name].period
        if seconds * args.fps < 2:
            raise ToolpuppetError(f"--seconds {seconds:g} at --fps {args.fps:g} is less than 2 frames")
        if seconds * args.fps > QUALITY_MAX_FRAMES:
            raise ToolpuppetError(f"--seconds {seconds:g} at --fps {args.fps:g} is {seconds * args.fps:.0f} frames; "
                                  f"quality animates at most {QUALITY_MAX_FRAMES}")
        model = profile.extras.get("avatar")
        if model is not None:
            from .avatars.avatar_quality import compare_on_avatar

            rows = compare_on_avatar(profile, name, args.seconds, args.fps)
        else:
            rows = compare(profile, name, args.seconds, args.fps)
        on = f" on {model.path.name} (its own hand bones)" if model is not None else ""
        print(f"\n{profile.name}: motion {name}, {seconds:g} s at {args.fps:g} Hz{on}")
        print(format_table(rows))
    return 0


def _cmd_mocap_import(args: argparse.Namespace) -> int:
    from .mocap import describe, import_mocap, read_joint_map, write_take

    joints = read_joint_map(args.joints) if args.joints else None
    take = import_mocap(args.file, args.tool, joint_map=joints, mirror=args.mirror)
    print("\n".join(describe(take)))
    if args.out:
        for path in write_take(take, args.out):
            print(f"wrote {path}")
    return 0


def _cmd_naturalness(args: argparse.Namespace) -> int:
    from .mocap import read_joint_map
    from .naturalness import heading_line, naturalness, write_report

    joints = read_joint_map(args.joints) if args.joints else None
    frames = None
    if args.held_out is not None:
        from toolpuppet.core.mocap_fit import held_out_frames

        from .mocap import read_bvh
        try:
            frames = held_out_frames(read_bvh(args.bvh).n_frames, args.held_out)
        except ValueError as e:
            raise ToolpuppetError(f"--held-out: {e}") from None
    nat = naturalness(args.bvh, args.tool, joint_map=joints, frames=frames, mirror=args.mirror)
    print(heading_line(nat))
    print(nat.table())
    if args.report:
        for line in write_report(nat, args.report):
            print(line)
    return 0


def _first_motion(profile) -> str:
    if not profile.motions:
        raise ToolpuppetError(f"profile {profile.name!r} names no motions; give --motion")
    from toolpuppet.core.motions import motion

    return motion(profile.motions[0]).name


def _view(args: argparse.Namespace, playlist, cycle_s=None) -> int:
    from .viewer.app import Outputs, ViewOptions
    from .viewer.run import run_viewer

    opts = ViewOptions(ghost=not args.no_ghost, skeleton=args.skeleton)
    return run_viewer(playlist, headless=args.headless, frames=args.frames, seconds=args.seconds, size=args.size,
                      screenshot=args.screenshot, cycle_s=cycle_s, options=opts, samples=args.msaa,
                      loop_kwargs={"delay_ms": args.delay_ms, "predict_ms": args.predict_ms, "avatar": args.avatar},
                      hud=not args.no_hud,
                      outputs=Outputs(record=args.record, vmc=args.vmc))


def _cmd_demo(args: argparse.Namespace) -> int:
    from toolpuppet.core.motions import MOTIONS

    from .profiles import load_profile, profile_names

    tools = [args.tool] if args.tool else profile_names()
    playlist = [(f"sim://{_first_motion(load_profile(t))}", t) for t in tools]
    cycle = args.cycle if args.cycle is not None else max(MOTIONS[playlist[0][0][len("sim://"):]].period, 8.0)
    try:
        return _view(args, playlist, cycle_s=cycle)
    except (ToolpuppetError, OSError, KeyboardInterrupt):
        raise   # a bad argument, a file or a socket: named as such, not blamed on OpenGL
    except Exception as e:  # no OpenGL at all here (no EGL/Mesa, no display): show the numbers instead
        print(f"toolpuppet demo: cannot render ({type(e).__name__}: {e}); headless rendering needs Mesa's EGL "
              "(Debian: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri). Showing the quality table instead.",
              file=sys.stderr)
        args.motion, args.seconds, args.fps = None, None, 60.0
        return _cmd_quality(args)


def _cmd_live(args: argparse.Namespace) -> int:
    import os

    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if not args.console and (args.headless or display):
        return _view(args, [(args.source, args.tool)])
    from .live import run_live   # --console, or no display to open the window on: the text-only loop

    return run_live(args.source, args.tool, args.seconds, args.record, vmc=args.vmc, avatar=args.avatar)


def _cmd_replay(args: argparse.Namespace) -> int:
    from .replay import run_replay

    return run_replay(args.session, tool=args.tool, speed=args.speed, fast=args.fast, headless=args.headless,
                      t_from=getattr(args, "from"), t_to=args.to, exports=args.export, vmc=args.vmc,
                      report=args.report, video=args.video, rate=args.rate, bvh_units=args.bvh_units,
                      avatar=args.avatar)


def _cmd_emulate(args: argparse.Namespace) -> int:
    if args.device == "serial":
        from .emulate_serial import run_serial_emulator

        return run_serial_emulator(args.protocol, args.motion, args.rate, args.noise, args.dropouts, args.garbage,
                                   corrupt=args.corrupt, baud=args.baud, seconds=args.seconds, link=args.link,
                                   seed=args.seed)
    if args.device == "can":
        from .emulate_can_run import record_can_session, run_can_emulator

        if args.session:
            detail = record_can_session(args.session, args.rig, args.motion, seconds=args.seconds or 6.0,
                                        mode=args.mode, faults=not args.no_faults)
            print(f"recorded {args.session}: {detail.get('frames', 0)} frames, {detail.get('groups', 0)} joint vectors")
            for line in detail.get("problems", []) + detail.get("events", []):
                print(f"  on the bus: {line}")
            return 0
        return run_can_emulator(args.rig, args.motion, transport=args.transport, channel=args.channel, link=args.link,
                                bitrate=args.bitrate, mode=args.mode, rate=args.rate, heartbeat_ms=args.heartbeat_ms,
                                speed=args.speed, seconds=args.seconds, record=args.record,
                                reply_delay_ms=args.reply_delay_ms)
    from .emulate_oak import record_emulated_session, run_oak_emulator

    if args.record:
        result = record_emulated_session(args.record, args.motion, args.seconds, fps=args.fps, seed=args.seed,
                                         record_frames=args.record_frames, frames_s=args.frames_for or math.inf)
        print(f"recorded {args.record}")
    else:
        result = run_oak_emulator(args.motion, args.seconds, fps=args.fps, seed=args.seed)
    print(result.summary())
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from . import calibrate

    if args.what in ("grip", "imu-mount", "posture") and args.output is None:
        from .profiles import resolve_profile   # written over: say now, not after the calibration

        check_output_file(resolve_profile(args.tool), "--tool (written over without --output)")
    if args.what == "grip":
        return calibrate.calibrate_grip(args.tool, args.source, args.hand, args.grip, args.output,
                                        seconds=args.seconds, force=args.force)
    if args.what == "imu-mount":
        return calibrate.calibrate_imu_mount(args.tool, args.source, args.output, poses=tuple(args.poses.split(",")),
                                             heading=not args.no_heading, force=args.force)
    if args.what == "posture":
        if args.from_bvh:
            if args.examples:
                raise ToolpuppetError("calibrate posture: give --from EXAMPLES.toml or --from-bvh CLIPS, not both")
            from .calibrate_mocap import calibrate_posture_from_bvh

            return calibrate_posture_from_bvh(args.tool, args.from_bvh, args.output, held_out=args.held_out,
                                                        outputs=args.outputs.split(",") if args.outputs else None,
                                                        rounds=args.rounds, table=args.table)
        if not args.examples:
            raise ToolpuppetError("calibrate posture: give --from EXAMPLES.toml or --from-bvh CLIPS")
        return calibrate.calibrate_posture(args.tool, args.examples, args.output, nodes=args.nodes,
                                           kernel=args.kernel, smoothing=args.smoothing, force=args.force)
    if args.what == "can-zero":
        from .calibrate_can import can_zero

        return can_zero(args.source, args.rig, output=args.output, samples=args.samples, timeout=args.timeout,
                        max_spread_counts=args.max_spread_counts, dry_run=args.dry_run)
    from .calibrate_camera import calibrate_camera

    calib = calibrate_camera(args.source, world_tag_id=args.tag_id, world_tag_size=args.tag_size,
                             world_tag_position=tuple(args.tag_position), seconds=args.seconds, out=args.output,
                             name=args.name)
    print(calib.report())
    return 0


def _cmd_avatar(args: argparse.Namespace) -> int:
    if args.what == "make-test":
        from .avatars.make_test import write_test_avatars

        for kind, path in write_test_avatars(args.directory, triangles=args.triangles).items():
            print(f"{kind}: {path}")
        return 0
    from .avatars.avatar import load_avatar

    a = load_avatar(args.file)
    s = a.skeleton
    print(f"{a.path}: {a.format} '{a.name}', {a.n_nodes} nodes, {len(a.bones)} humanoid bones, "
          f"{sum(len(m.indices) // 3 for m in a.meshes)} triangles")
    print(f"  stature {s.stature:.3f} m, legs {s.leg_length:.3f} m, arms "
          f"{s.length('l_elbow') + s.length('l_wrist'):.3f} m + hand {s.length('l_hand'):.3f} m, "
          f"foot {s.foot_length:.3f} m")
    missing = sorted(set(s.names) - set(a.fit.present) - {"l_hand", "r_hand"})
    if missing:
        print(f"  no bone for {', '.join(missing)}: placed where the avatar's tree stays exact")
    return 0


def _cmd_setup_imu(args: argparse.Namespace) -> int:
    from toolpuppet.drivers.serial_imu import setup_imu

    return setup_imu(args.port, args.protocol, baud=args.baud, rate=args.rate, new_baud=args.new_baud,
                     save=not args.no_save)


def _sources_help() -> str:
    from toolpuppet.drivers.uri import schemes

    return "sources: " + "; ".join(schemes().values())


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="toolpuppet",
        description="A tracked tool (IMU, CAN encoders, depth camera) drives a natural whole-body avatar: "
                    "the trunk blended from base poses, the arms by IK. Start with `toolpuppet demo`.")
    sub = parser.add_subparsers(dest="command", required=True)

    q = sub.add_parser("quality", help="blend+IK against the IK-only baseline on a built-in motion")
    q.add_argument("--tool", help="profile name from calibration/ or a profile file (default: all)")
    q.add_argument("--motion", help="built-in motion (default: the profile's own)")
    q.add_argument("--seconds", type=SECONDS, help="length (default: one period of the motion)")
    q.add_argument("--fps", type=RATE_HZ, default=60.0, help="frame rate (default 60)")
    add_avatar_flag(q)
    q.set_defaults(func=_cmd_quality)

    mc = sub.add_parser("mocap", help="motion capture: import a BVH actor as posture and a tool trajectory")
    mc_sub = mc.add_subparsers(dest="mocap_command", required=True)
    mi = mc_sub.add_parser("import", help="a BVH clip as the actor's joints, posture, tool trajectory and blend parameters")
    mi.add_argument("file", help="the .bvh file")
    mi.add_argument("--tool", required=True, help="profile name from calibration/ or a profile file")
    mi.add_argument("--joints", metavar="TOML", help="explicit joint map: [joints] role = \"joint name\" "
                    "(default: CMU, Mixamo and Unity-humanoid names)")
    mi.add_argument("--mirror", action="store_true", help="swap the actor's left and right "
                    "(a left-handed actor for a right-handed profile)")
    mi.add_argument("--out", metavar="DIR", type=output_dir("--out"), help="write NAME.npz and NAME_tool.csv (a csv:// source) here")
    mi.set_defaults(func=_cmd_mocap_import)

    na = sub.add_parser("naturalness", help="the avatar against a real actor (BVH): posture and hands, "
                        "blend+IK beside IK-only")
    na.add_argument("--bvh", required=True, help="the .bvh clip of a real person using the tool")
    na.add_argument("--tool", required=True, help="profile name from calibration/ or a profile file")
    na.add_argument("--joints", metavar="TOML", help="explicit joint map (see `mocap import --joints`)")
    na.add_argument("--mirror", action="store_true", help="swap the actor's left and right "
                    "(a left-handed actor for a right-handed profile)")
    na.add_argument("--held-out", type=HELD_OUT, metavar="SHARE", help="score only the clip's last SHARE of frames, "
                    "those `calibrate posture --from-bvh --held-out SHARE` never fits on (e.g. 0.3)")
    na.add_argument("--report", metavar="DIR", type=output_dir("--report"), help="also write the table, JSON and plots of actor against avatar here")
    na.set_defaults(func=_cmd_naturalness)

    lv = sub.add_parser("live", help="run a tracked source into the avatar", epilog=_sources_help())
    lv.add_argument("--source", default="sim://hammer_strikes", help="source URI (default sim://hammer_strikes)")
    lv.add_argument("--tool", default="hammer", help="profile name from calibration/ or a profile file")
    lv.add_argument("--seconds", type=SECONDS, help="stop after this long")
    add_output_flags(lv)
    lv.add_argument("--console", action="store_true",
                    help="no window: print the source status each second (also without a display)")
    add_view_flags(lv, seconds=False)
    add_avatar_flag(lv)
    lv.set_defaults(func=_cmd_live)

    rp = sub.add_parser("replay", help="replay a recorded session: exports, report, VMC, video")
    rp.add_argument("session", help="session directory (recorded with live --record)")
    pace = rp.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=SPEED, default=1.0, help="pace of what is streamed or shown (default 1)")
    pace.add_argument("--fast", action="store_true", help="stream as fast as possible")
    rp.add_argument("--headless", action="store_true", help="no window")
    rp.add_argument("--from", type=TIME_POINT, metavar="S", help="start, seconds from the session's start")
    rp.add_argument("--to", type=TIME_POINT, metavar="S", help="end, seconds from the session's start")
    rp.add_argument("--export", action="append", metavar="PATH", type=output_file("--export", makes_folders=True), help="write .bvh, .glb, .vrma, .csv or .npz (repeatable; on the --avatar's rig when given)")
    rp.add_argument("--bvh-units", choices=["m", "cm"], default="m",
                    help="BVH units: m for Blender's default import (default), cm for MotionBuilder")
    rp.add_argument("--vmc", metavar="HOST:PORT", nargs="?", const="127.0.0.1:39539", type=vmc_target,
                    help="stream over VMC (OSC/UDP; default 127.0.0.1:39539)")
    rp.add_argument("--report", metavar="DIR", type=output_dir("--report"), help="write the quality table and plots into DIR")
    rp.add_argument("--video", metavar="OUT.mp4", type=output_file("--video"), help="render headless to a video (needs ffmpeg)")
    rp.add_argument("--tool", help="tool profile (default: the session's)")
    rp.add_argument("--rate", type=RATE_HZ, help="frame rate, Hz (default: the session's sample rate)")
    add_avatar_flag(rp)
    rp.set_defaults(func=_cmd_replay)

    em = sub.add_parser("emulate", help="emulate a device with its real wire protocol (no hardware)")
    em_sub = em.add_subparsers(dest="device", required=True)
    es = em_sub.add_parser("serial", help="a serial IMU on a pseudo-terminal")
    es.add_argument("--protocol", choices=["witmotion", "bno08x-rvc"], default="witmotion")
    es.add_argument("--motion", default="hammer", help="tool motion or tool name (default hammer)")
    es.add_argument("--rate", type=RATE_HZ, help="output rate in Hz (default: the device's)")
    es.add_argument("--noise", type=number(0, 180), default=0.0, help="orientation noise, degrees")
    es.add_argument("--dropouts", type=FRACTION, default=0.0, help="fraction of packets dropped")
    es.add_argument("--garbage", type=FRACTION, default=0.0, help="fraction of packets followed by garbage bytes")
    es.add_argument("--corrupt", type=FRACTION, default=0.0, help="fraction of packets with a bad checksum")
    es.add_argument("--baud", type=BAUD, help="line rate (default: the device's factory default)")
    es.add_argument("--seconds", type=SECONDS, help="stop after this long")
    es.add_argument("--link", help="also make this symlink to the pty (survives unplug/replug)")
    es.add_argument("--seed", type=SEED, default=0)
    es.set_defaults(func=_cmd_emulate)

    ec = em_sub.add_parser("can", help="a rig of CiA 406 encoders (SLCAN pty, socketcan or virtual bus)")
    ec.add_argument("--rig", default="drill_rail", help="rig description from calibration/rigs (default drill_rail)")
    ec.add_argument("--motion", default="drill", help="tool motion or tool name (default drill)")
    ec.add_argument("--transport", choices=["slcan", "socketcan", "virtual"], default="slcan",
                    help="slcan: a pty another process opens as can://slcan/<pty> (default)")
    ec.add_argument("--channel", default="toolpuppet-rig", help="socketcan or virtual channel name")
    ec.add_argument("--link", help="also make this symlink to the SLCAN pty")
    ec.add_argument("--bitrate", type=number(10_000, 1_000_000, integer=True), help="bus bitrate (default: the rig file's)")
    ec.add_argument("--mode", choices=["sync", "event"], help="SYNC-driven or event-driven PDOs (default: the rig file's)")
    ec.add_argument("--rate", type=RATE_HZ, help="PDO rate, Hz")
    ec.add_argument("--speed", type=SPEED, default=1.0, help="motion playback speed")
    ec.add_argument("--seconds", type=SECONDS, help="stop after this long")
    ec.add_argument("--heartbeat-ms", type=number(0, 65535, lo_open=True), help="heartbeat period of every encoder, ms (default: the rig file's)")
    ec.add_argument("--record", metavar="LOG", type=output_file("--record"), help="also log every frame (.asc or .log, python-can formats)")
    ec.add_argument("--reply-delay-ms", type=delay_pair, metavar="MEDIAN,MAX",
                    help="replies leave a random delay after their SYNC or tick, e.g. 1.2,34 (a busy adapter)")
    ec.add_argument("--session", metavar="DIR", type=output_dir("--session"), help="instead of serving the bus: record a replayable session "
                    "(python-can's virtual bus into the can:// driver's recorder, --seconds long, default 6)")
    ec.add_argument("--no-faults", action="store_true", help="--session without the lab-bus faults midway "
                    "(a wrong DLC, an unknown id, an EMCY, the last encoder lost and started again)")
    ec.set_defaults(func=_cmd_emulate)
    eo = em_sub.add_parser("oak", help="render what an OAK-D sees of a tagged tool and run the host tag chain")
    eo.add_argument("--motion", default="rag", help="tool motion or tool name (default rag)")
    eo.add_argument("--seconds", type=number(0, 3600, lo_open=True), default=2.0, help="how long (default 2)")
    eo.add_argument("--fps", type=number(0, 120, lo_open=True), default=30.0, help="camera frame rate (default 30)")
    eo.add_argument("--seed", type=SEED, default=0)
    eo.add_argument("--record", metavar="DIR", type=output_dir("--record"), help="record the emulated session (detections) to DIR")
    eo.add_argument("--record-frames", action="store_true", help="with --record: keep the mono and depth frames too")
    eo.add_argument("--frames-for", type=number(0, 3600, lo_open=True), metavar="S",
                    help="with --record-frames: keep the frames of the first S seconds only (the detections of all)")
    eo.set_defaults(func=_cmd_emulate)

    ca = sub.add_parser("calibrate", help="calibrate grips, IMU mounting, posture maps, CAN zero or camera extrinsics")
    ca_sub = ca.add_subparsers(dest="what", required=True)
    cg = ca_sub.add_parser("grip", help="grip point by pivoting the tool about the held grip, then its orientation")
    cg.add_argument("--source", required=True, help="source URI tracking the tool")
    cg.add_argument("--hand", choices=["left", "right"], help="which hand's grip (default: the profile's first)")
    cg.add_argument("--grip", choices=["guided", "keep", "overhand", "underhand", "pistol", "two-handed"],
                    help="grip orientation: from a guided pose, kept, or a named grip")
    cg.add_argument("--seconds", type=number(0, 600, lo_open=True), default=8.0, help="how long to rock the tool (default 8)")
    ci = ca_sub.add_parser("imu-mount", help="IMU-to-tool rotation from the tool held still in known orientations")
    ci.add_argument("--source", required=True, help="serial://… source of the IMU")
    ci.add_argument("--poses", default="flat,upright,side", help="poses to hold, in order (default flat,upright,side)")
    ci.add_argument("--no-heading", action="store_true", help="do not store the heading (it resets at power-up)")
    cp = ca_sub.add_parser("posture", help="fit the profile's posture map to example (blend → posture) pairs")
    cp.add_argument("--from", dest="examples", help="EXAMPLES.toml with the example pairs")
    cp.add_argument("--from-bvh", nargs="+", metavar="BVH", help="fit the posture map to real actors in these clips "
                    "(FILE@mirror: the actor mirrored left-right; FILE@FIRST-LAST: only those frames)")
    cp.add_argument("--held-out", type=HELD_OUT, default=0.3, help="--from-bvh: share of each clip's last frames "
                    "never fitted on (default 0.3)")
    cp.add_argument("--outputs", help="--from-bvh: the posture names to fit, comma-separated (default: all measured, "
                    "a sliding grip's grip_slide_l/_r included); exactly a joined function's outputs fit its constants")
    cp.add_argument("--table", type=number(2, 12, integer=True), metavar="N", help="--from-bvh: fit a table of N nodes "
                    "over the fitted frames' range of the profile's one blend input instead of the learned map")
    cp.add_argument("--rounds", type=number(0, 20, integer=True), default=2, help="--from-bvh: refinements against the animated avatar "
                    "(default 2; 0 fits the actor's measures as they are)")
    cp.add_argument("--nodes", choices=["examples", "keep"], default="examples", help="table nodes: at the examples or kept")
    cp.add_argument("--kernel", default="thin_plate", help="learned map kernel (default thin_plate)")
    cp.add_argument("--smoothing", type=number(0, 1e6), default=0.0, help="learned map ridge term (0 interpolates)")
    for c in (cg, ci, cp):
        c.add_argument("--tool", required=True, help="profile name from calibration/ or a profile file")
        c.add_argument("--output", type=output_file("--output"),
                       help="write the calibrated profile here (default: over the profile)")
        c.add_argument("--force", action="store_true", help="write even when the fit is not good enough")
    cz = ca_sub.add_parser("can-zero", help="record the rig encoders' current counts as its home pose")
    cz.add_argument("--source", required=True, help="can://… source of the rig")
    cz.add_argument("--rig", default="drill_rail", help="rig description (default drill_rail)")
    cz.add_argument("--output", type=output_file("--output"), help="write the rig file here (default: over the rig file)")
    cz.add_argument("--samples", type=number(1, 100_000, integer=True), default=20, help="readings to average (default 20)")
    cz.add_argument("--timeout", type=number(0, 3600, lo_open=True), default=10.0,
                    help="give up after this long, s (default 10)")
    cz.add_argument("--max-spread-counts", type=number(0, 2**31 - 1, integer=True), default=4,
                    help="refuse when an encoder moves more than this while zeroing (default 4)")
    cz.add_argument("--dry-run", action="store_true", help="show the counts, write nothing")
    cc = ca_sub.add_parser("camera", help="camera→world extrinsics from a world tag of known pose")
    cc.add_argument("--source", default="oak://", help="oak:// source (default oak://; oak://?emulate=rag_wipe to try)")
    cc.add_argument("--tag-id", type=number(0, 65535, integer=True), default=0, help="the world tag's id (default 0)")
    cc.add_argument("--tag-size", type=number(0, 5, lo_open=True), default=0.16, help="its printed size, m (default 0.16)")
    cc.add_argument("--tag-position", type=number(-50, 50), nargs=3, default=(0.519, -0.70, 1.45), metavar=("X", "Y", "Z"),
                    help="its centre in the world, m")
    cc.add_argument("--seconds", type=number(0, 600, lo_open=True), default=3.0, help="how long to watch it (default 3)")
    cc.add_argument("--name", default="oak", help="calibration name: calibration/camera_<name>.json")
    cc.add_argument("--output", type=output_file("--output"), help="write here instead")
    for c in (cg, ci, cp, cz, cc):
        c.set_defaults(func=_cmd_calibrate)

    si = sub.add_parser("setup-imu", help="configure a serial IMU (rate, baud, quaternion output) and save")
    si.add_argument("port", help="serial device, e.g. /dev/ttyUSB0")
    si.add_argument("--protocol", choices=["witmotion"], default="witmotion")
    si.add_argument("--baud", type=setup_baud, default="auto", help="current baud rate, or auto (default)")
    si.add_argument("--rate", type=RATE_HZ, default=100.0, help="output rate, Hz (default 100)")
    si.add_argument("--new-baud", type=BAUD, default=115200, help="baud rate to switch to (default 115200)")
    si.add_argument("--no-save", action="store_true", help="do not save to the device's flash")
    si.set_defaults(func=_cmd_setup_imu)

    av = sub.add_parser("avatar", help="avatar files: show what is read from one, or write the test avatars")
    av_sub = av.add_subparsers(dest="what", required=True)
    ai = av_sub.add_parser("info", help="read an avatar (.vrm, .glb, .gltf or a .toml bone map) and show its skeleton")
    ai.add_argument("file")
    am = av_sub.add_parser("make-test", help="write the project's test avatars (VRM 1.0, VRM 0.x, Mixamo glTF)")
    am.add_argument("directory", type=output_dir("directory"))
    am.add_argument("--triangles", type=number(12, 1_000_000, integer=True), default=2400, help="about this many triangles each (default 2400)")
    for c in (ai, am):
        c.set_defaults(func=_cmd_avatar)

    d = sub.add_parser("demo", help="the embedded default: every tool on the sim:// source, in the window")
    d.add_argument("--tool", help="only this profile")
    d.add_argument("--cycle", type=SECONDS, help="seconds per tool when cycling (default: a motion period, at least 8)")
    add_output_flags(d)
    add_view_flags(d)
    add_avatar_flag(d)
    d.set_defaults(func=_cmd_demo)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line for the user ("toolpuppet: warning: …"), not Python's file:line form."""
    print(f"toolpuppet: warning: {message}", file=file or sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:   # a bad option (2, its one line already printed) or --help (0)
        return int(e.code or 0)
    warnings.showwarning = _show_warning
    func: Callable[[argparse.Namespace], int] = args.func
    if args.command in ("live", "demo", "calibrate"):
        # Driver threads then get the interpreter within 0.5 ms of a frame arriving instead of
        # Python's default 5 ms: the difference between p99 8.6 ms and 1.4 ms from a CAN frame to
        # its sample (bench/bench_can.py --switch-interval-ms).
        sys.setswitchinterval(0.0005)
    try:
        return func(args)
    except ToolpuppetError as e:
        print(f"toolpuppet: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
