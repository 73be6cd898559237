"""The command line's argument types and the flag groups several subcommands share.

Every number goes through `number` (core.config_reader.number_from_text: finite, whole where it
must be, within the bounds a run or a device can have), every output path is checked writable
before any work is done, and a bad value is one argparse error line naming what was wrong.
"""

from __future__ import annotations

import argparse

from toolpuppet.core.config_reader import number_from_text
from toolpuppet.core.errors import ToolpuppetError

from .output_paths import check_output_dir, check_output_file


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, integer: bool = False):
    """An argparse type: a finite number (whole when `integer`) in [lo, hi], lo excluded when `lo_open`."""
    def parse(text: str):
        try:
            return number_from_text(text, lo=lo, hi=hi, lo_open=lo_open, integer=integer)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return parse


# The command line's number kinds (a day of seconds is far beyond any run; rates a device can have).
SECONDS = number(0, 7 * 86400, lo_open=True)
TIME_POINT = number(0, 7 * 86400)
RATE_HZ = number(0, 1000, lo_open=True)
SPEED = number(0, 1000, lo_open=True)
FRACTION = number(0, 1)
SEED = number(0, 2**32 - 1, integer=True)
HELD_OUT = number(0, 0.9)   # a share of a clip's frames kept out of a fit
BAUD = number(50, 12_000_000, integer=True)


def output_file(option: str, *, makes_folders: bool = False):
    """An argparse type: a file path that can be written (checked before any work is done)."""
    def parse(text: str) -> str:
        try:
            check_output_file(text, option, makes_folders=makes_folders)
        except ToolpuppetError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix(f"{option} {text}: ")) from None
        return text
    return parse


def output_dir(option: str):
    """An argparse type: a folder that exists and can be written, or can be made."""
    def parse(text: str) -> str:
        try:
            check_output_dir(text, option)
        except ToolpuppetError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix(f"{option} {text}: ")) from None
        return text
    return parse


def vmc_target(text: str) -> str:
    """An argparse type: HOST:PORT whose host resolves (so a typo is named, not blamed on the GPU)."""
    import socket

    from .vmc import parse_hostport

    try:
        host, port = parse_hostport(text)
        socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except ToolpuppetError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix(f"--vmc {text!r}: ")) from None
    except (OSError, UnicodeError) as e:
        raise argparse.ArgumentTypeError(f"cannot resolve host {host!r} ({getattr(e, 'strerror', None) or e})") from None
    return text


def setup_baud(text: str):
    """`setup-imu --baud`: a line rate, or auto (probe the module's)."""
    return "auto" if text == "auto" else BAUD(text)


def delay_pair(text: str) -> tuple[float, float]:
    """`MEDIAN,MAX` milliseconds, 0 < median <= max <= 1000."""
    try:
        med, top = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give MEDIAN,MAX in ms, e.g. 1.2,34") from None
    if not 0 < med <= top <= 1000:
        raise argparse.ArgumentTypeError(f"{text!r}: needs 0 < median <= max <= 1000 ms")
    return med, top


MAX_VIEW_SIZE = 8192


def view_size(text: str) -> tuple[int, int]:
    """`--size WIDTHxHEIGHT` of the viewer, each 1..MAX_VIEW_SIZE pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if 0 < w <= MAX_VIEW_SIZE and 0 < h <= MAX_VIEW_SIZE:
            return w, h
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"size {text!r} is not WIDTHxHEIGHT, each 1..{MAX_VIEW_SIZE} (e.g. 1280x720)")


def add_view_flags(p: argparse.ArgumentParser, seconds: bool = True) -> None:
    """The viewer's flags (app/viewer): window by default, --headless renders offscreen via EGL."""
    p.add_argument("--headless", action="store_true", help="render offscreen through EGL (no window)")
    p.add_argument("--frames", type=number(1, 10**9, integer=True), help="stop after N frames")
    if seconds:
        p.add_argument("--seconds", type=SECONDS, help="stop after S seconds")
    p.add_argument("--screenshot", metavar="PNG", type=output_file("--screenshot"), help="save the last frame as a PNG")
    p.add_argument("--size", type=view_size, default=(1280, 720), help="WxH (default 1280x720)")
    p.add_argument("--no-ghost", action="store_true", help="hide the IK-only baseline ghost (key G)")
    p.add_argument("--skeleton", action="store_true", help="show the skeleton overlay (key K)")
    p.add_argument("--no-hud", action="store_true", help="hide the HUD (key H)")
    p.add_argument("--msaa", type=number(0, 16, integer=True),
                   help="multisamples (default 4 headless or on a GPU, 0 on a software GL window)")
    p.add_argument("--delay-ms", type=number(0, 1000), default=10.0,
                   help="interpolate this far behind the newest sample (default 10)")
    p.add_argument("--predict-ms", type=number(0, 30), default=0.0, help="predict ahead, at most 30 ms (default 0)")


def add_avatar_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--avatar", metavar="FILE", help="solve on this avatar's skeleton: a VRM 1.0 / VRM 0.x (.vrm), glTF "
                   "(.glb/.gltf, bones by Mixamo/Unity/our names) or a .toml bone map (model = …, [bones])")


def add_output_flags(p: argparse.ArgumentParser) -> None:
    """Recording and VMC: the same in the window, headless and with --console."""
    p.add_argument("--record", metavar="DIR", type=output_dir("--record"),
                   help="record the raw input to a session directory (in the window key C stops the take and "
                        "starts the next, DIR-2 …)")
    p.add_argument("--vmc", metavar="HOST:PORT", nargs="?", const="127.0.0.1:39539", type=vmc_target,
                   help="stream the pose over VMC (OSC/UDP; default 127.0.0.1:39539)")
