"""`toolpuppet` command line: one subcommand per job, each a thin layer over core/drivers/app."""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from toolpuppet.core.errors import ToolpuppetError


def _cmd_quality(args: argparse.Namespace) -> int:
    from toolpuppet.core.metrics import format_table
    from toolpuppet.core.motions import MOTIONS
    from toolpuppet.core.quality import compare

    from .profiles import load_profile, profile_names

    tools = [args.tool] if args.tool else profile_names()
    if args.motion and args.motion not in MOTIONS:
        raise ToolpuppetError(f"unknown motion {args.motion!r}; built-in motions are {', '.join(MOTIONS)}")
    for tool in tools:
        profile = load_profile(tool)
        name = args.motion or profile.motions[0]
        rows = compare(profile, name, args.seconds, args.fps)
        seconds = args.seconds if args.seconds is not None else MOTIONS[name].period
        print(f"\n{profile.name}: motion {name}, {seconds:g} s at {args.fps:g} Hz")
        print(format_table(rows))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    print("toolpuppet demo: every tool profile animated by its built-in motion, blend+IK against the IK-only baseline")
    args.motion, args.seconds, args.fps = None, None, 60.0
    return _cmd_quality(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="toolpuppet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    q = sub.add_parser("quality", help="blend+IK against the IK-only baseline on a built-in motion")
    q.add_argument("--tool", help="profile name from calibration/ or a profile file (default: all)")
    q.add_argument("--motion", help="built-in motion (default: the profile's own)")
    q.add_argument("--seconds", type=float, help="length (default: one period of the motion)")
    q.add_argument("--fps", type=float, default=60.0, help="frame rate (default 60)")
    q.set_defaults(func=_cmd_quality)

    d = sub.add_parser("demo", help="the embedded default: every tool, no hardware")
    d.add_argument("--tool", help="only this profile")
    d.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except ToolpuppetError as e:
        print(f"toolpuppet: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
