"""Fuzzing the input files a user hands toolpuppet: CSV trajectories, session manifests and record
streams. For every input, as a user meets it: either it is read, or it is refused with ONE line
naming the file (and the line, byte offset or key), never a traceback; within bounded time and
memory; through `toolpuppet replay` the exit status is 0 or 2. Hypothesis where it fits (random
mutations of real files), plus the worst cases of issue #14 in a subprocess with a memory limit.
"""

import contextlib
import copy
import io
import json
import resource
import shutil
import subprocess
import sys
import time
import tracemalloc
import warnings
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from toolpuppet.app.cli import main
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.session import SessionError, SessionTruncatedWarning, read_manifest
from toolpuppet.drivers.session_replay import replay_samples
from toolpuppet.drivers.uri import open_source

LOGS = Path(__file__).resolve().parents[1] / "replay_logs"
TIME_S = 10.0              # per input, on a loaded machine
PEAK_BYTES = 200 << 20     # Python and numpy allocations while reading one input
FUZZ = settings(max_examples=30, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@contextlib.contextmanager
def bounded():
    """Time and (traced) memory of the block, asserted against TIME_S and PEAK_BYTES."""
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        yield
    finally:
        took = time.monotonic() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert took < TIME_S, f"took {took:.1f} s"
    assert peak < PEAK_BYTES, f"peak {peak >> 20} MiB"


def one_line(message: str, *places: str) -> None:
    assert "\n" not in message.strip() and "Traceback" not in message, message
    assert any(p in message for p in places), f"{message!r} names none of {places}"


# --- CSV ---------------------------------------------------------------------------------------
GOOD_ROWS = [f"{k / 100:.2f},{0.5 + k / 1000:.4f},-0.2,1.1,0,0,0,1" for k in range(40)]

cells = st.one_of(st.sampled_from(["", "nan", "inf", "-inf", "1e308", "-0", "abc", "1000", "5", '"1,2"', "0x10",
                                   "\x00", "9" * 70_000]),
                  st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=8))
rows = st.lists(cells, min_size=0, max_size=10).map(",".join)


@st.composite
def csv_files(draw) -> bytes:
    header = draw(st.sampled_from(["time,x,y,z,qx,qy,qz,qw", "Time,X,Y,Z,qX,qY,qZ,qW", "t,x,y", "", "# a comment",
                                   "Frame,Time (Seconds),X,Y,Z,X,Y,Z,W"]))
    lines = [header] + list(GOOD_ROWS)
    for _ in range(draw(st.integers(0, 6))):
        lines.insert(draw(st.integers(0, len(lines))), draw(rows))
    data = "\n".join(lines).encode("utf-8")
    if draw(st.booleans()):                       # raw damage: a byte flipped, cut, bytes inserted
        k = draw(st.integers(0, len(data)))
        data = data[:k] + draw(st.binary(max_size=16)) + data[k + draw(st.integers(0, 8)):]
    return data


@FUZZ
@given(data=csv_files(), query=st.sampled_from(["", "?units=mm", "?up=y&quat=wxyz", "?time_unit=ms"]))
def test_csv_read_or_refused_in_one_line(tmp_path, data, query):
    p = tmp_path / "take.csv"
    p.write_bytes(data)
    with bounded():
        try:
            drv = open_source(f"csv://{p}{query}&speed=max" if query else f"csv://{p}?speed=max")
            drv.open()
        except SourceError as e:
            one_line(str(e), str(p))
            return
        st_ = drv.status()
        drv.close()
    tr = drv.trajectory
    assert tr.valid.any() and len(tr.t) == len(tr.pos) == len(tr.valid)
    assert st_.errors == tr.errors and (not tr.errors or "line" in st_.last_error)


# --- manifests -----------------------------------------------------------------------------------
SESSIONS = ["serial_hammer", "can_drill", "camera_rag"]
json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10 ** 20, 10 ** 20),
                                     st.floats(allow_nan=False), st.text(max_size=12)),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                                       max_size=3), max_leaves=6)


def paths_of(doc, prefix=()):
    """Every key path of a JSON document (dict keys and list indices)."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += paths_of(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += paths_of(v, prefix + (i,))
    return out


@st.composite
def manifests(draw):
    name = draw(st.sampled_from(SESSIONS))
    m = json.loads((LOGS / name / "manifest.json").read_text())
    if name == "camera_rag":        # replay its detections: frames are not copied (and slow)
        m["streams"] = [s for s in m["streams"] if s["kind"] != "oak-frames"]
    m = copy.deepcopy(m)
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from([p for p in paths_of(m) if p]))
        parent = m
        for k in where[:-1]:
            parent = parent[k]
        if draw(st.booleans()):
            parent[where[-1]] = draw(json_values)
        elif isinstance(parent, dict):
            del parent[where[-1]]
    return name, m


@FUZZ
@given(case=manifests())
def test_manifest_read_or_refused_naming_the_key(tmp_path, case):
    name, m = case
    d = tmp_path / "s"
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(LOGS / name, d, ignore=shutil.ignore_patterns("oak_frames.tprec"))
    (d / "manifest.json").write_text(json.dumps(m))
    with bounded():
        try:
            read_manifest(d)
        except SessionError as e:
            one_line(str(e), f"{d}/manifest.json")
            return
        try:
            src = open_source(f"replay://{d}?speed=max")
            src.open()
            src.close()
        except SourceError as e:
            one_line(str(e), str(d))


@pytest.mark.parametrize("name", SESSIONS)
def test_replay_of_a_mutated_manifest_exits_0_or_2_with_one_line(tmp_path, name):
    """A few mutations through the whole `toolpuppet replay` (decode, animate): exit status and
    output as a user sees them."""
    m = json.loads((LOGS / name / "manifest.json").read_text())
    m["streams"] = [s for s in m["streams"] if s["kind"] != "oak-frames"]
    for k, edit in enumerate([lambda s: s.update(kind=7), lambda s: s.update(file="x.tprec"),
                              lambda s: s.update(pivot={"pivot_world": "abc"}, nodes=[0], intrinsics=[])]):
        d = tmp_path / f"{name}-{k}"
        shutil.copytree(LOGS / name, d, ignore=shutil.ignore_patterns("oak_frames.tprec"))
        mm = copy.deepcopy(m)
        edit(mm["streams"][-1])
        (d / "manifest.json").write_text(json.dumps(mm))
        out, err = io.StringIO(), io.StringIO()
        with bounded(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(["replay", str(d), "--fast", "--headless"])
        assert rc in (0, 2) and "Traceback" not in out.getvalue() + err.getvalue()
        if rc == 2:
            one_line(err.getvalue(), str(d))


# --- record streams ------------------------------------------------------------------------------
@FUZZ
@given(cut=st.integers(0, 120_000), flips=st.lists(st.tuples(st.integers(0, 119_999), st.integers(1, 255)),
                                                   max_size=3))
def test_damaged_stream_replays_to_the_cut_or_is_refused_at_its_offset(tmp_path, cut, flips):
    d = tmp_path / "s"
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(LOGS / "serial_hammer", d)
    f = d / "serial.tprec"
    data = bytearray(f.read_bytes()[:cut])
    for at, x in flips:
        if at < len(data):
            data[at] ^= x
    f.write_bytes(bytes(data))
    with bounded(), warnings.catch_warnings():
        warnings.simplefilter("ignore", SessionTruncatedWarning)
        try:
            replay_samples(d)
        except (SessionError, SourceError) as e:
            one_line(str(e), str(f))
            assert "offset" in str(e) or "header" in str(e)


# --- the worst cases, as a user runs them ------------------------------------------------------------
def run_limited(args, timeout=60):
    """`toolpuppet ARGS` in a subprocess limited to 4 GiB of address space (its imports take ~1.5;
    the 1 GB inputs of issue #14 ran out of memory after 50 s)."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "toolpuppet.app.cli", *args], capture_output=True, text=True,
                       timeout=timeout, preexec_fn=limit)
    return r, time.monotonic() - t0


@pytest.mark.parametrize("make, place", [
    (lambda d: _link(d / "zero.csv", "/dev/zero"), "zero.csv"),
    (lambda d: _sparse(d / "garbage.csv", 1 << 30), "garbage.csv"),
    (lambda d: _write(d / "cell.csv", b"time,x,y,z,qx,qy,qz,qw\n0," + b"7" * 200_000 + b",0,1,0,0,0,1\n"), "line 2"),
])
def test_worst_csv_inputs_end_quickly_with_one_line(tmp_path, make, place):
    p = make(tmp_path)
    r, took = run_limited(["live", "--console", "--source", f"csv://{p}", "--tool", "hammer", "--seconds", "2"])
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode == 2 and took < 30 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(lines) == 1 and place in lines[0], lines


def test_worst_manifests_end_quickly_with_one_line(tmp_path):
    for k, fill in enumerate([lambda p: p.write_text("[" * 100_000), lambda p: _sparse(p, 1 << 30)]):
        d = tmp_path / f"s{k}"
        shutil.copytree(LOGS / "serial_hammer", d)
        fill(d / "manifest.json")
        r, took = run_limited(["replay", str(d), "--fast", "--headless"])
        lines = (r.stdout + r.stderr).strip().splitlines()
        assert r.returncode == 2 and took < 30 and len(lines) == 1 and f"{d}/manifest.json" in lines[0], lines


def _link(p: Path, target: str) -> Path:
    p.symlink_to(target)
    return p


def _write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def _sparse(p: Path, size: int) -> Path:
    """`size` bytes of NULs that take no disk (a hole), then a little garbage."""
    with open(p, "wb") as f:
        f.truncate(size)
        f.seek(size)
        f.write(b"\xff garbage \x00\n")
    return p
