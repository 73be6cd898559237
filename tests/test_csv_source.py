"""csv:// refuses what cannot be a trajectory with one line naming the place, and counts the rows it
cannot use (drivers/csv_source.py)."""

import os
import time

import pytest

from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.csv_source import MAX_LINE, MAX_PREAMBLE, read_trajectory
from toolpuppet.drivers.uri import open_source

HEADER = b"time,x,y,z,qx,qy,qz,qw\n"


def rows(n, pos="1,0.2,1.5", quat="0,0,0,1", dt=0.01):
    return b"".join(f"{k * dt:.4f},{pos},{quat}\n".encode() for k in range(n))


def refused(tmp_path, data: bytes, query: str = "") -> str:
    p = tmp_path / "take.csv"
    p.write_bytes(data)
    with pytest.raises(SourceError) as e:
        open_source(f"csv://{p}{query}").open()
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg
    return msg


def test_non_utf8_byte_named_by_line_and_offset(tmp_path):
    data = HEADER + rows(2) + b"0.02,1,0.2,\xff1.5,0,0,0,1\n"
    msg = refused(tmp_path, data)
    at = data.index(b"\xff")
    assert "line 4" in msg and f"byte offset {at}" in msg and "0xff" in msg


def test_long_cell_and_endless_line_refused(tmp_path):
    msg = refused(tmp_path, HEADER + b"0," + b"9" * 200_000 + b",0,1,0,0,0,1\n")
    assert "line 2" in msg and "longer than 64 KiB" in msg
    assert MAX_LINE < 200_000


def test_dev_zero_and_fifo_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    for target in ("/dev/zero", str(fifo)):
        t0 = time.monotonic()
        with pytest.raises(SourceError, match="pipe or device"):
            open_source(f"csv://{target}").open()
        assert time.monotonic() - t0 < 5


def test_garbage_refused_after_a_bounded_read(tmp_path):
    # 8 MiB of text lines that never make a header: refused once MAX_PREAMBLE is passed
    line = b"hello,this,is,not,a,trajectory\n"
    msg = refused(tmp_path, line * (8 * MAX_PREAMBLE // len(line)))
    assert "no header" in msg and "1 MiB" in msg and f"line {MAX_PREAMBLE // len(line) + 2}" in msg
    # and after valid rows, a megabyte of lines without a time value is refused the same way
    msg = refused(tmp_path, HEADER + rows(10) + b"x,1,2,3,0,0,0,1\n" * (2 * MAX_PREAMBLE // 16))
    assert "no row with a time value" in msg


def test_millimetres_without_units_refused_naming_the_option(tmp_path):
    data = HEADER + rows(50, pos="1000,200,1500")
    msg = refused(tmp_path, data)
    assert "units=mm" in msg and "from the origin" in msg
    p = tmp_path / "ok.csv"
    p.write_bytes(data)
    assert abs(read_trajectory(str(p), units="mm").pos[0, 0] - 1.0) < 1e-12
    msg = refused(tmp_path, HEADER + rows(50, pos="100,20,150"))       # centimetres
    assert "units=cm" in msg


def test_time_in_milliseconds_without_time_unit_refused(tmp_path):
    msg = refused(tmp_path, HEADER + rows(50, dt=4.1667))
    assert "time_unit=ms" in msg


@pytest.mark.parametrize("quat, why", [("0,0,0,5", "norm is not 1"), ("0,0,0,nan", "NaN or infinite"),
                                       ("0,0,0,inf", "NaN or infinite"), ("0,0,0,abc", "not a number")])
def test_all_rows_invalid_refused_with_the_reason(tmp_path, quat, why):
    msg = refused(tmp_path, HEADER + rows(20, quat=quat))
    assert "none of its 20 rows" in msg and why in msg and "line 2" in msg


def test_bad_rows_counted_as_errors_occlusions_not(tmp_path):
    data = HEADER + rows(4) + b"0.04,nan,0,1,0,0,0,1\n0.05,1,0,1,0,0,0,5\n0.06,,,,,,,\n0.07,1e9,0,0,0,0,0,1\n"
    p = tmp_path / "take.csv"
    p.write_bytes(data)
    drv = open_source(f"csv://{p}?speed=max")
    drv.open()
    st = drv.status()
    drv.close()
    assert st.errors == 3
    assert "1 row with a NaN or infinite value (first at line 6)" in st.last_error
    assert "norm is not 1 (first at line 7)" in st.last_error and "beyond 30 m (first at line 9)" in st.last_error
    assert st.detail["valid_rows"] == 4 and st.detail["rejected"]["an empty cell (occluded)"] == 1


@pytest.mark.parametrize("speed", ["0", "-1", "nan", "inf", "abc"])
def test_speed_out_of_range_refused(tmp_path, speed):
    p = tmp_path / "take.csv"
    p.write_bytes(HEADER + rows(3))
    with pytest.raises(SourceError, match=r"speed=.*must be a number > 0 \(1 = real time\), or max"):
        open_source(f"csv://{p}?speed={speed}")
