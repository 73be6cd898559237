"""Source URIs, the driver interface, sim://, csv:// and the pivot model."""

import math
import threading
import time

import numpy as np
import pytest

from toolpuppet.core.motions import MOTIONS
from toolpuppet.core.rotations import quat_angle, quat_from_axis_angle, quat_rotate
from toolpuppet.drivers.base import SourceError, wait_until_due
from toolpuppet.drivers.pivot import DEFAULT_PIVOTS, PivotModel, euler_zyx_quat, pivot_for_tool
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.uri import open_source, parse_source_uri, register_scheme, schemes


def test_parse_uri_targets():
    assert parse_source_uri("serial:///dev/ttyUSB0?protocol=witmotion&baud=9600").target == "/dev/ttyUSB0"
    assert parse_source_uri("serial://COM5?protocol=witmotion").target == "COM5"
    u = parse_source_uri("csv://rel/take%201.csv?units=mm")
    assert u.target == "rel/take 1.csv" and u.query == {"units": "mm"}
    assert parse_source_uri("sim://hammer").target == "hammer"


def test_unknown_scheme_lists_the_valid_ones():
    with pytest.raises(SourceError) as e:
        open_source("tcp://host:1")
    msg = str(e.value)
    for s in ("sim://", "csv://", "serial://", "replay://"):
        assert s in msg
    with pytest.raises(SourceError, match="not a source URI"):
        open_source("/dev/ttyUSB0")


def test_unknown_or_bad_option_lists_the_valid_ones():
    with pytest.raises(SourceError) as e:
        open_source("serial:///dev/x?protocol=witmotion&bogus=1")
    assert "bogus" in str(e.value) and "protocol" in str(e.value) and "baud" in str(e.value)
    with pytest.raises(SourceError, match="not one of"):
        open_source("serial:///dev/x?protocol=nmea")
    with pytest.raises(SourceError, match="needs protocol"):
        open_source("serial:///dev/x")
    with pytest.raises(SourceError, match="choose from"):
        open_source("serial:///dev/x?protocol=witmotion&rate=33")
    with pytest.raises(SourceError, match="no configuration"):
        open_source("serial:///dev/x?protocol=bno08x-rvc&rate=100")
    with pytest.raises(SourceError, match="rate"):
        open_source("sim://hammer?rate=fast")
    with pytest.raises(SourceError, match="unknown motion"):
        open_source("sim://juggling")


def test_a_new_scheme_is_one_registration_line():
    register_scheme("fake", "toolpuppet.drivers.sim:SimSource", "fake://<motion>")
    try:
        assert "fake" in schemes()
        assert open_source("fake://hammer").motion.name == "hammer_strikes"
    finally:
        from toolpuppet.drivers import uri
        uri._REGISTRY.pop("fake")


def test_sim_source_plays_the_motion_in_real_time():
    drv = open_source("sim://bat_swing?rate=200&noise=0&rot_noise=0&jitter=0")
    ring = RingBuffer(1024)
    with drv:
        t0 = time.monotonic_ns()
        drv.start(ring)
        time.sleep(0.5)
        st = drv.status()
        elapsed = (time.monotonic_ns() - t0) * 1e-9
    got = ring.read_new()
    # paced by the clock, whatever the machine's load (a sleep may overshoot, a thread start late):
    # never ahead of real time, and never behind by more than a starved thread's catch-up
    assert 20 <= len(got) <= elapsed * 200 + 2 and st.connected
    assert all(s.host_time_ns - t0 >= s.device_time * 1e9 - 2e6 for s in got)
    t = np.array([s.device_time for s in got])
    pos, quat = MOTIONS["bat_swing"](t)
    assert np.allclose([s.position for s in got], pos) and np.allclose([s.orientation for s in got], quat)
    assert [s.seq for s in got] == list(range(len(got)))
    assert drv.status().state == "closed"


def test_sim_noise_and_dropouts():
    drv = open_source("sim://rag?rate=500&noise=0.01&dropouts=0.2&seed=3")
    ring = RingBuffer(1024)
    drv.start(ring)
    time.sleep(0.4)
    drv.close()
    got = ring.read_new()
    pos, _ = MOTIONS["rag_wipe"](np.array([s.device_time for s in got]))
    err = np.array([s.position for s in got]) - pos
    assert 0.005 < err.std() < 0.02
    # every sequence number up to the last delivered one was delivered or dropped; samples dropped
    # after it (the source ran on until close) are counted too
    assert [s.seq for s in got] == sorted({s.seq for s in got})
    gaps = got[-1].seq + 1 - len(got)
    assert 0 < gaps <= drv.status().device_drops <= gaps + 5


def write_csv(path, header, rows):
    with open(path, "w") as f:
        f.write("# exported by a mocap program\n")
        if header:
            f.write(header + "\n")
        for r in rows:
            f.write(",".join("" if v is None else repr(float(v)) for v in r) + "\n")


def test_csv_yup_millimetres_converted(tmp_path):
    # Y-up file frame: X left, Y up, Z forward. A tool 1 m forward, 0.2 m left, 1.5 m up, yawed 90°
    # (about our Z = the file's Y).
    q_file = quat_from_axis_angle(np.array([0, 1.0, 0]), math.pi / 2)
    rows = [[0.0, 200.0, 1500.0, 1000.0, *q_file], [0.01, None, None, None, None, None, None, None],
            [0.02, 200.0, 1500.0, 1000.0, *q_file]]
    p = tmp_path / "take.csv"
    write_csv(p, "Time,X,Y,Z,qX,qY,qZ,qW", rows)
    drv = open_source(f"csv://{p}?units=mm&up=y&speed=max")
    ring = RingBuffer(16)
    drv.start(ring)
    assert drv.join(2.0)
    drv.close()
    got = ring.read_new()
    assert [s.valid for s in got] == [True, False, True]
    assert np.allclose(got[0].position, [1.0, 0.2, 1.5])
    assert np.degrees(quat_angle(got[0].orientation, quat_from_axis_angle(np.array([0, 0, 1.0]), math.pi / 2))) < 1e-6
    assert [s.device_time for s in got] == [0.0, 0.01, 0.02]
    assert got[2].host_time_ns - got[0].host_time_ns == 20_000_000   # the file's own clock


def test_csv_headerless_wxyz_and_errors(tmp_path):
    p = tmp_path / "t.csv"
    write_csv(p, None, [[0, 1, 2, 3, 1, 0, 0, 0], [1, 1, 2, 3, 1, 0, 0, 0]])
    drv = open_source(f"csv://{p}?quat=wxyz&speed=max")
    ring = RingBuffer(8)
    drv.start(ring)
    drv.join(2.0)
    drv.close()
    assert np.allclose(ring.latest().orientation, [0, 0, 0, 1])
    with pytest.raises(SourceError, match="cannot read"):
        open_source(f"csv://{tmp_path}/missing.csv").open()
    with pytest.raises(SourceError, match="mirror"):
        open_source(f"csv://{p}?axes=x,y,-z")
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(SourceError, match="no header"):
        open_source(f"csv://{tmp_path}/bad.csv").open()


def test_pivot_model_inverts_the_hammer_motion():
    m = MOTIONS["hammer_strikes"]
    t = np.linspace(3.3 * 0.7 + 0.01, 3.3, 40)           # after the move to the first nail
    pos, quat = m(t)
    p2, q2 = DEFAULT_PIVOTS["hammer"].tool_pose(quat)
    assert np.abs(p2 - pos).max() < 1e-9 and np.degrees(quat_angle(q2, quat)).max() < 1e-5


def test_pivot_mount_and_heading():
    mount = euler_zyx_quat(0, 0, 90)                    # IMU glued on rotated 90° about the tool's z
    pm = PivotModel(np.array([0.0, 0.0, 1.0]), np.array([-0.3, 0, 0]), mount, heading_deg=30.0)
    q_tool = euler_zyx_quat(10, 20, 40)
    qh = euler_zyx_quat(0, 0, 30)
    from toolpuppet.core.rotations import quat_conj, quat_mul
    q_imu = quat_mul(quat_conj(qh), quat_mul(q_tool, mount))   # what the IMU would report
    pos, q = pm.tool_pose(q_imu)
    assert np.degrees(quat_angle(q, q_tool)) < 1e-5
    assert np.allclose(pos + quat_rotate(q, np.array([-0.3, 0, 0])), [0, 0, 1.0])
    assert pivot_for_tool("bat", heading_deg=5.0).heading_deg == 5.0
    with pytest.raises(ValueError):
        pivot_for_tool("kazoo")


def test_replay_pacing_waits_at_speed_and_ends_on_stop():
    """A paced replay (csv://, replay://, can://log, oak://?replay) waits for each record's time at
    `speed` × real time, not at all at speed=max, and a stop ends the wait at once."""
    stop = threading.Event()
    start = time.monotonic_ns()
    assert wait_until_due(stop, start, 3600.0, math.inf)
    assert time.monotonic_ns() - start < 50e6                        # max: no wait
    assert wait_until_due(stop, start, 0.2, 2.0)                     # 0.2 s of take at 2x: due 0.1 s in
    assert 0.095 <= (time.monotonic_ns() - start) * 1e-9 < 1.0
    threading.Timer(0.05, stop.set).start()
    t0 = time.monotonic()
    assert not wait_until_due(stop, time.monotonic_ns(), 3600.0, 1.0)
    assert time.monotonic() - t0 < 1.0


def test_every_shipped_tool_has_an_imu_pivot_on_its_own_motion():
    """An orientation-only IMU places the tool by its kind's pivot: every shipped tool has one, and
    it sits within 0.5 m of where the tool's built-in motion carries that point on the median (the
    drill and the rag travel, so the pivot is their work's middle); the generic pivot, at the
    origin, would put the tool on the floor at the feet."""
    from toolpuppet.app.profiles import SHIPPED_TOOLS, load_profile
    from toolpuppet.core.motions import motion
    for tool in SHIPPED_TOOLS:
        assert tool in DEFAULT_PIVOTS, tool
        pm = DEFAULT_PIVOTS[tool]
        m = motion(load_profile(tool).motions[0])
        pos, quat = m(np.arange(int(m.period * 30)) / 30)
        point = pos + quat_rotate(quat, pm.pivot_in_tool)
        assert np.linalg.norm(np.median(point, axis=0) - pm.pivot_world) < 0.5, tool
