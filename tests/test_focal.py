"""Focal-length sources: CSV and DJI-style SRT logs, constants, coverage of the video."""

import numpy as np
import pytest
from zoomcorr.host.focal import ConstantFocal, FocalLog, focal_source, read_focal_log

from zoomcorr import InputError

# The shape of a DJI drone's .SRT telemetry (one block per frame, fields in brackets).
DJI_SRT = """1
00:00:00,000 --> 00:00:00,033
<font size="28">FrameCnt: 1, DiffTime: 33ms
2024-05-02 10:11:12.345
[iso: 100] [shutter: 1/1000.0] [fnum: 2.8] [ev: 0] [focal_len: 24.00] [latitude: 46.1] [longitude: 6.1]</font>

2
00:00:00,033 --> 00:00:00,067
<font size="28">FrameCnt: 2, DiffTime: 34ms
2024-05-02 10:11:12.379
[iso: 100] [shutter: 1/1000.0] [fnum: 2.8] [ev: 0] [focal_len: 30.50] [latitude: 46.1] [longitude: 6.1]</font>

3
00:00:01,000 --> 00:00:01,033
<font size="28">FrameCnt: 3, DiffTime: 33ms
[iso: 100] [focal_len: 50.00]</font>
"""


def test_csv_by_frame_and_time(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("frame,focal_mm\n0,4\n10,14\n\n20,24\n")
    log = read_focal_log(p)
    assert [log.at(i, 0.0) for i in (0, 5, 10, 15, 20)] == [4, 9, 14, 19, 24]
    assert log.uncovered() is None
    p.write_text("time_s,focal_mm\n0,4\n1,8\n")
    log = read_focal_log(p)
    assert log.key == "time_s" and log.at(99, 0.5) == pytest.approx(6.0)


@pytest.mark.parametrize("text, match", [
    ("frame,focal_mm\n0,4\n0,5\n", "does not increase"),
    ("frame,focal_mm\n0,4\nx,5\n", "line 3"),
    ("a,b\n1,2\n", "needs a header"),
    ("frame,focal_mm\n0,-4\n", "focal length > 0"),
    ("frame,focal_mm\n", "no rows"),
    ("1\n00:00:00,000 --> 00:00:00,033\n[iso: 100]\n", "without any 'focal_len'"),
])
def test_bad_logs_name_the_problem(tmp_path, text, match):
    p = tmp_path / "log.txt"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        read_focal_log(p)


def test_dji_srt_by_time(tmp_path):
    p = tmp_path / "DJI_0001.SRT"
    p.write_text(DJI_SRT)
    log = read_focal_log(p)
    assert log.key == "time_s" and list(log.focal_mm) == [24.0, 30.5, 50.0]
    np.testing.assert_allclose(log.keys, [0.0, 0.033, 1.0])
    assert log.span == (0.0, pytest.approx(1.033))
    assert log.at(0, 0.0) == 24.0
    assert log.at(1, 0.033) == 30.5
    # between entries: linear in time
    assert log.at(5, (0.033 + 1.0) / 2) == pytest.approx((30.5 + 50.0) / 2)
    assert log.uncovered() is None


def test_uncovered_span_is_reported_and_strict_refuses(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("frame,focal_mm\n0,4\n9,8\n")
    log = read_focal_log(p)
    for i in range(15):
        log.at(i, i / 25)
    msg = log.uncovered()
    assert "5 frame(s)" in msg and "frames 10-14" in msg and "frame 0 to frame 9" in msg
    strict = read_focal_log(p, strict=True)
    assert strict.at(9, 0.36) == 8
    with pytest.raises(InputError, match="frame 10 .* outside .*strict"):
        strict.at(10, 0.4)


def test_constant_and_choice():
    assert ConstantFocal(7).at(123, 4.5) == 7.0
    with pytest.raises(InputError, match="> 0"):
        ConstantFocal(-1)
    with pytest.raises(InputError, match="exactly one"):
        focal_source(5.0, "log.csv")
    with pytest.raises(InputError, match="exactly one"):
        focal_source()
    log = FocalLog("frame", [0, 1], [3, 4])
    assert focal_source(focal_log=log) is log
