"""Hostile command lines and source-URI options: exit status 2 and one line naming the option,
never a traceback, a hang or unbounded memory; every number any option takes is checked one way.
"""

import argparse
import contextlib
import io
import math
import os
import sys
import tempfile

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.app.cli import build_parser, main
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.uri import driver_class, schemes

from subprocess_limits import run_limited


def _actions(parser: argparse.ArgumentParser, prefix=()):
    """(subcommand path, action) of every option and positional of every subcommand."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _actions(sub, prefix + (name,))
        elif a.option_strings or a.dest not in ("help",):
            yield prefix, a


def test_no_option_takes_a_bare_int_or_float():
    """int and float accept nan, inf and 20-digit numbers; every number goes through cli_args.number."""
    bare = [f"{' '.join(p)} {a.option_strings}" for p, a in _actions(build_parser()) if a.type in (int, float)]
    assert bare == []


def _number_options():
    out = []
    for path, a in _actions(build_parser()):
        if a.option_strings and getattr(a.type, "__qualname__", "").startswith("number."):
            out.append((path, a.option_strings[0], a.nargs))
    return out


NUMBER_OPTIONS = _number_options()


def test_every_numeric_option_is_found():
    names = {f"{' '.join(p)} {o}" for p, o, _ in NUMBER_OPTIONS}
    assert {"quality --seconds", "quality --fps", "replay --rate", "live --seconds", "demo --cycle",
            "emulate serial --baud", "calibrate can-zero --samples", "calibrate camera --tag-position"} <= names
    assert len(NUMBER_OPTIONS) > 30


_TEXTS = (st.sampled_from(["0", "-2", "nan", "inf", "-inf", "1e6", "1e308", "99999999999999999999", "", "x",
                           "0x10", "1_000", " 5", "1e-320", "-0"])
          | st.floats(allow_nan=True, allow_infinity=True).map(repr)
          | st.integers().map(str)
          | st.text(max_size=8))


def _required(path) -> list[str]:
    """The positionals and required options a subcommand needs to get as far as its options."""
    extra = {("replay",): ["replay_logs/serial_hammer"], ("setup-imu",): ["/dev/null"],
             ("avatar", "make-test"): [tempfile.gettempdir()], ("naturalness",): ["--bvh", "x.bvh", "--tool", "bat"]}
    args = list(extra.get(path, []))
    if path[:1] == ("calibrate",):
        args += {"grip": ["--source", "sim://drill", "--tool", "drill"],
                 "imu-mount": ["--source", "sim://drill", "--tool", "drill"],
                 "posture": ["--from", "x.toml", "--tool", "drill"],
                 "can-zero": ["--source", "can://virtual/x"], "camera": []}[path[1]]
    return args


@settings(max_examples=250, deadline=None)
@given(option=st.sampled_from(NUMBER_OPTIONS), text=_TEXTS)
def test_any_number_text_parses_in_range_or_is_one_line_naming_the_option(option, text):
    path, name, nargs = option
    values = [text] * (nargs if isinstance(nargs, int) else 1)
    parser = build_parser()
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):
            args = parser.parse_args([*path, *_required(path), f"{name}={values[0]}" if nargs is None else name,
                                      *(values[1:] if nargs is None else values)])
    except SystemExit as e:
        err = stderr.getvalue()
        assert e.code == 2
        lines = err.strip().splitlines()
        assert len(lines) == 1 and f"argument {name}" in lines[0] and "Traceback" not in err, err
        return
    v = getattr(args, name.lstrip("-").replace("-", "_"))
    for x in (v if isinstance(v, list) else [v]):
        assert isinstance(x, (int, float)) and math.isfinite(x)


def _run(argv, capsys):
    rc = main(argv)
    c = capsys.readouterr()
    return rc, c.out, c.err


@pytest.mark.parametrize("argv, phrase", [
    (["quality", "--tool", "drill", "--seconds", "0"], "argument --seconds: must be in (0,"),
    (["quality", "--tool", "drill", "--seconds", "-2"], "argument --seconds: must be in (0,"),
    (["quality", "--tool", "drill", "--seconds", "nan"], "argument --seconds: 'nan' is not a finite number"),
    (["quality", "--tool", "drill", "--seconds", "inf"], "argument --seconds: 'inf' is not a finite number"),
    (["quality", "--tool", "drill", "--seconds", "1e6"], "argument --seconds: must be in (0,"),
    (["quality", "--tool", "drill", "--seconds", "86400"], "quality animates at most 200000"),
    (["quality", "--tool", "drill", "--seconds", "0.01"], "less than 2 frames"),
    (["quality", "--tool", "drill", "--fps", "0"], "argument --fps: must be in (0, 1000], not 0"),
    (["quality", "--tool", "drill", "--fps", "nan"], "argument --fps: 'nan' is not a finite number"),
    (["replay", "replay_logs/serial_hammer", "--rate", "-5"], "argument --rate: must be in (0, 1000], not -5"),
    (["replay", "replay_logs/serial_hammer", "--rate", "1e7"], "argument --rate: must be in (0, 1000], not 1e7"),
    (["replay", "replay_logs/serial_hammer", "--export", "/proc/o.csv"], "argument --export: cannot write there"),
    (["replay", "replay_logs/serial_hammer", "--export", "replay_logs"], "argument --export: cannot write there: is a directory"),
    (["replay", "replay_logs/serial_hammer", "--report", "/proc/r"], "argument --report: cannot write there"),
    (["quality", "--tool", "calibration"], "calibration: is a directory, not a tool profile"),
    (["quality", "--tool", "/dev/zero"], "/dev/zero: is a character device, not a tool profile"),
    (["live", "--console", "--seconds", "nan"], "argument --seconds: 'nan' is not a finite number"),
    (["demo", "--headless", "--frames", "2", "--screenshot", "/proc/x.png"], "argument --screenshot: cannot write there"),
    (["demo", "--headless", "--vmc", "no.such.host.invalid:1"], "argument --vmc: cannot resolve host 'no.such.host.invalid'"),
    (["demo", "--headless", "--vmc", "localhost:70000"], "argument --vmc: port 70000 is outside"),
    (["emulate", "serial", "--baud", "99999999999999999999"], "argument --baud: must be in [50, 12000000]"),
    (["setup-imu", "/dev/null", "--baud", "99999999999999999999"], "argument --baud: must be in [50, 12000000]"),
    (["calibrate", "grip", "--tool", "/proc/drill.toml", "--source", "sim://pivot_rock"],
     "--tool (written over without --output) /proc/drill.toml: cannot write there"),
    (["demo", "--size", "100000x100000"], "argument --size: size '100000x100000' is not WIDTHxHEIGHT"),
])
def test_hostile_option_is_exit_2_and_one_line(argv, phrase, capsys, monkeypatch):
    monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    rc, out, err = _run(argv, capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and phrase in lines[0] and "Traceback" not in err, err


@pytest.mark.parametrize("uri, phrase", [
    ("serial:///dev/ttyUSB9?protocol=witmotion&baud=99999999999999999999", "option baud='99999999999999999999'"),
    ("sim://drill_push?rate=nan", "option rate='nan': 'nan' is not a finite number"),
    ("sim://drill_push?rate=1e9", "option rate='1e9': must be in (0, 10000]"),
    ("sim://drill_push?seed=-1", "option seed='-1'"),
    ("oak://?emulate=rag_wipe&tag=600", "option tag='600': must be in [0, 586]"),
    ("can://virtual/x?bitrate=99999999999999999999", "option bitrate="),
    ("can://virtual/x?sync=1e9", "option sync='1e9': must be in [0, 10000]"),
    ("oak://?emulate=rag_wipe&fps=1e9", "option fps='1e9': must be in (0, 120]"),
])
def test_hostile_uri_option_is_one_line_naming_it(uri, phrase, capsys):
    rc, out, err = _run(["live", "--console", "--source", uri, "--seconds", "1"], capsys)
    assert rc == 2 and phrase in out + err and "Traceback" not in out + err, out + err


def _uri_number_options():
    out = []
    for scheme in schemes():
        try:
            cls = driver_class(scheme)
        except SourceError:
            continue                      # its optional package is not installed here
        out += [(cls, k) for k, o in cls.options.items()
                if getattr(o.parse, "__qualname__", "").startswith("number_option.")]
    return out


URI_NUMBERS = _uri_number_options()


@settings(max_examples=200, deadline=None)
@given(option=st.sampled_from(URI_NUMBERS), text=_TEXTS)
def test_any_uri_number_parses_finite_or_is_a_source_error(option, text):
    cls, key = option
    try:
        v = cls.parse_options({key: text})[key]
    except SourceError as e:
        assert f"option {key}=" in str(e) and "\n" not in str(e)
        return
    assert isinstance(v, (int, float)) and math.isfinite(v)


CLI = [sys.executable, "-m", "toolpuppet.app.cli"]


@pytest.mark.parametrize("argv", [
    ["live", "--console", "--seconds", "nan"],
    ["quality", "--tool", "drill", "--seconds", "1e6"],
    ["replay", "replay_logs/serial_hammer", "--rate", "1e7"],
])
def test_former_hangs_and_memory_blowups_end_fast_in_a_bounded_process(argv):
    """These hung (live --seconds nan) or asked for gigabytes; now: exit 2 in seconds under 2 GiB."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = run_limited([*CLI, *argv], memory_mib=2048, seconds=60, cwd=root)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.wall_s < 30


def test_export_into_a_folder_yet_to_be_made_is_allowed(tmp_path):
    """replay makes an export's missing folders: the check before the replay accepts them."""
    args = build_parser().parse_args(["replay", "replay_logs/serial_hammer", "--export",
                                      str(tmp_path / "new" / "deeper" / "take.bvh")])
    assert args.export == [str(tmp_path / "new" / "deeper" / "take.bvh")]
    assert main(["replay", "x", "--export", "/proc/new/take.bvh"]) == 2   # /proc takes no folder
