"""Zoom keys and the camera's own telemetry: MISB ST 0601 KLV, telemetry-parser's output, laws keyed by
field of view or zoom position."""

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from zoomcorr.calib.calibrate import templates_from
from zoomcorr.calib.zoomfit import fit_zoom_law
from zoomcorr.host import klv
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.focal import ConstantFocal, read_focal_log
from zoomcorr.host.telemetry import from_samples
from zoomcorr.host.zoomlaw import PAPER_LAW
from zoomcorr.perf.clips import write_video

from zoomcorr import InputError

av = pytest.importorskip("av")
EXE = shutil.which("zoomcorr", path=str(Path(sys.executable).parent))
SENSOR_MM = 4.8
W, H, N, FPS = 240, 192, 30, 20            # the paper camera's 5:4 frame, scaled


def run(*args):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=300, check=False)


def hfov_of(f_mm, width=SENSOR_MM):
    return math.degrees(2 * math.atan(width / (2 * f_mm)))


def bcc16(data):
    """The checksum as ST 0601 writes it: a running sum, even bytes shifted into the high half."""
    total = 0
    for i, b in enumerate(data):
        total = (total + (b << 8 if i % 2 == 0 else b)) % 65536
    return total


# -- packets ---------------------------------------------------------------------------------------------

#: ST 0601's published example values, with their encodings as the standard lists them.
EXAMPLE_TIME = bytes.fromhex("000459F4A6AA4AA8")        # 2008-10-24T00:13:29.913Z
EXAMPLE_HFOV = bytes.fromhex("CD9C")                    # 144.5713 degrees
EXAMPLE_VFOV = bytes.fromhex("D917")                    # 152.6436 degrees


def example_packet(hfov=EXAMPLE_HFOV, corrupt=False):
    body = b"\x02\x08" + EXAMPLE_TIME + b"\x10\x02" + hfov + b"\x11\x02" + EXAMPLE_VFOV + b"\x41\x01\x0d"
    head = bytes.fromhex("060E2B34020B01010E01030101000000") + bytes([len(body) + 4])
    partial = head + body + b"\x01\x02"
    cs = bcc16(partial) ^ (1 if corrupt else 0)
    return partial + cs.to_bytes(2, "big")


def test_the_standards_example_values_decode():
    h, v, t = klv.reading(example_packet())
    assert h == pytest.approx(144.5713, abs=180 / 65535)
    assert v == pytest.approx(152.6436, abs=180 / 65535)
    assert t == 1224807209913000                       # microseconds since 1970
    import datetime
    assert datetime.datetime.fromtimestamp(t / 1e6, datetime.timezone.utc).isoformat() == \
        "2008-10-24T00:13:29.913000+00:00"
    # our encoder writes the same bytes as the hand-built packet
    items = {2: EXAMPLE_TIME, 16: EXAMPLE_HFOV, 17: EXAMPLE_VFOV, 65: b"\x0d"}
    assert klv.encode(items) == example_packet()
    assert klv.fov_bytes(144.5713) == EXAMPLE_HFOV


def test_bad_packets_say_why():
    with pytest.raises(klv.KlvError, match="checksum"):
        klv.decode(example_packet(corrupt=True))
    with pytest.raises(klv.KlvError, match="unknown key"):
        klv.decode(b"\x06\x0e\x2b\x34" + bytes(20))
    with pytest.raises(klv.KlvError, match="truncated"):
        klv.decode(example_packet()[:30])
    with pytest.raises(klv.KlvError, match="outside 0-180"):
        klv.reading(example_packet(hfov=b"\x00\x00"))
    no_fov = klv.encode({2: EXAMPLE_TIME})
    with pytest.raises(klv.KlvError, match="tag 16"):
        klv.reading(no_fov)


def test_long_lengths_and_several_packets_in_one_payload():
    big = klv.encode({2: EXAMPLE_TIME, 16: EXAMPLE_HFOV, 3: b"M" * 300})     # BER long form (0x82 ...)
    assert big[16] == 0x82
    assert klv.reading(big)[0] == pytest.approx(144.5713, abs=0.003)
    packets, problems = klv.split_packets(big + example_packet() + b"\x00\x01")
    assert len(packets) == 2 and problems


def test_asynchronous_klv_is_timed_by_tag_2():
    t0 = 1_700_000_000_000_000
    payloads = [(None, klv.encode({2: (t0 + k * 100_000).to_bytes(8, "big"), 16: klv.fov_bytes(40 - k)}))
                for k in range(5)]
    log = klv.collect(payloads)
    assert log.keys.tolist() == pytest.approx([0, 0.1, 0.2, 0.3, 0.4])
    assert log.at(2, 0.2) == pytest.approx(38, abs=0.003)
    with pytest.raises(InputError, match="neither PTS nor precision time stamps"):
        klv.collect([(None, klv.encode({16: klv.fov_bytes(30)}))])


# -- through a video -------------------------------------------------------------------------------------

def focal_at(t):
    return 4 + 36 * t / ((N - 1) / FPS)


def views():
    from zoomcorr.demo import sample_path
    from zoomcorr.host.imageio import read_image
    photo = read_image(sample_path())
    return [np.ascontiguousarray(photo[10 + 3 * i:10 + 3 * i + H, 20 + 5 * i:20 + 5 * i + W]) for i in range(N)]


def packets(rate=10, bad=(), missing=()):
    out = []
    for k in range(int((N - 1) / FPS * rate) + 2):           # past the last frame, as a live feed runs on
        if k in missing:
            continue
        t = k / rate
        p = klv.encode({2: (1_700_000_000_000_000 + round(t * 1e6)).to_bytes(8, "big"),
                        16: klv.fov_bytes(hfov_of(focal_at(t))), 17: klv.fov_bytes(hfov_of(focal_at(t)) * 0.8)})
        out.append((t, p[:-1] + bytes([p[-1] ^ 0xFF]) if k in bad else p))
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("klv")
    write_video(d / "flight.ts", views(), fps=FPS, klv=packets())
    write_video(d / "bad.ts", views(), fps=FPS, klv=packets(bad={3}, missing={8, 9, 10, 11}))
    cal = Calibration.paper_camera()
    cal.sensor_width_mm = SENSOR_MM
    cal.save(d / "lens.json")
    (d / "log.csv").write_text("frame,focal_mm\n" + "".join(f"{i},{focal_at(i / FPS)!r}\n" for i in range(N)))
    return d


def decoded(path):
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="bgr24").astype(int) for f in c.decode(video=0)]


def test_klv_drives_the_correction_as_the_equivalent_csv_does(flight, tmp_path):
    a, b = tmp_path / "klv.ts", tmp_path / "csv.ts"
    r = run("correct", flight / "flight.ts", "-o", a, "--calib", flight / "lens.json", "--focal-source", "klv",
            "--crf", "0", "-q")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "at 4-40 mm" in r.stdout, r.stdout
    r = run("correct", flight / "flight.ts", "-o", b, "--calib", flight / "lens.json", "--focal-log",
            flight / "log.csv", "--crf", "0", "-q")
    assert r.returncode == 0, r.stderr
    diff = [np.abs(x - y).mean() for x, y in zip(decoded(a), decoded(b))]
    assert len(diff) == N and max(diff) < 0.5, diff
    raw = [np.abs(x - y).mean() for x, y in zip(decoded(flight / "flight.ts"), decoded(b))]
    assert max(raw) > 5 * max(max(diff), 0.1)                  # the correction is not a no-op
    with av.open(str(flight / "flight.ts")) as c:
        src = b"".join(bytes(p) for p in c.demux(c.streams.data[0]))
    with av.open(str(a)) as c:
        assert [s.type for s in c.streams] == ["video", "data"]
        out = b"".join(bytes(p) for p in c.demux(c.streams.data[0]))
    assert out == src and len(src) > 0                         # the KLV is still there, byte for byte


def test_bad_and_missing_packets_are_one_warning_and_strict_refuses(flight, tmp_path):
    r = run("correct", flight / "bad.ts", "-o", tmp_path / "out.ts", "--calib", flight / "lens.json",
            "--focal-source", "klv", "-q")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("zoomcorr: warning:"), r.stderr
    assert "1 KLV packet(s)" in lines[0] and "checksum" in lines[0] and "0.300" in lines[0]
    assert "gap" in lines[0] and "0.700-1.200 s" in lines[0], lines[0]
    r = run("correct", flight / "bad.ts", "-o", tmp_path / "strict.ts", "--calib", flight / "lens.json",
            "--focal-source", "klv", "--strict", "-q")
    assert r.returncode == 2 and "strict: refused" in r.stderr and "0.300 s" in r.stderr, r.stderr
    assert not (tmp_path / "strict.ts").exists()


def test_klv_needs_a_klv_stream_and_a_way_to_convert(flight, tmp_path):
    plain = tmp_path / "plain.mp4"
    write_video(plain, views()[:3], fps=FPS)
    r = run("correct", plain, "-o", tmp_path / "o.mp4", "--calib", flight / "lens.json", "--focal-source", "klv")
    assert r.returncode == 2 and "has no KLV data stream" in r.stderr, r.stderr
    Calibration.paper_camera().save(tmp_path / "nowidth.json")
    r = run("correct", flight / "flight.ts", "-o", tmp_path / "o.ts", "--calib", tmp_path / "nowidth.json",
            "--focal-source", "klv")
    assert r.returncode == 2 and "sensor's width" in r.stderr and "--sensor-width" in r.stderr, r.stderr
    r = run("correct", flight / "flight.ts", "-o", tmp_path / "o.ts", "--calib", flight / "lens.json",
            "--focal-source", "klv", "--focal", "5")
    assert r.returncode == 2 and "give exactly one of" in r.stderr


def test_batch_takes_the_klv(flight, tmp_path, ray_alone):
    r = run("batch", flight / "flight.ts", "-o", tmp_path / "out", "--calib", flight / "lens.json",
            "--focal-source", "klv", "--crf", "0", "-q", "--workers", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    r2 = run("correct", flight / "flight.ts", "-o", tmp_path / "one.ts", "--calib", flight / "lens.json",
             "--focal-source", "klv", "--crf", "0", "-q")
    assert r2.returncode == 0
    diff = [np.abs(x - y).max() for x, y in zip(decoded(tmp_path / "out" / "flight.ts"), decoded(tmp_path / "one.ts"))]
    assert len(diff) == N and max(diff) == 0


def test_pipe_says_it_takes_logs_and_constants(flight):
    r = subprocess.run([EXE, "pipe", "--size", f"{W}x{H}", "--calib", str(flight / "lens.json"), "--focal-source",
                        "klv"], input=b"", capture_output=True, timeout=60, check=False)
    assert r.returncode == 2 and b"the pipe takes --focal or --focal-log" in r.stderr, r.stderr


# -- laws keyed by what the camera reports --------------------------------------------------------------

def paper_samples():
    f = np.array([4.1, 5.6, 7.8, 13.2, 19.2, 29.0, 35.9, 43.0, 50.0])
    return f, PAPER_LAW.k1(f), PAPER_LAW.xc(f), PAPER_LAW.yc(f)


def test_a_law_keyed_by_field_of_view_corrects_as_the_millimetre_law():
    f, k1, xc, yc = paper_samples()
    mm = Calibration((720, 576), fit_zoom_law(f, k1, xc, yc), sensor_width_mm=SENSOR_MM)
    fov = Calibration((720, 576), fit_zoom_law(f / SENSOR_MM, k1, xc, yc, key="hfov_deg"))
    assert fov.zoom_key == "hfov_deg" and mm.law.choices == fov.law.choices
    for focal in (4.1, 6.0, 11.0, 25.0, 47.0):
        a = mm.at(focal)
        for model in (fov.at(hfov_of(focal)), mm.at(hfov_of(focal), key="hfov_deg")):
            for name in ("k1", "k2", "xc", "yc"):
                assert getattr(model, name) == pytest.approx(getattr(a, name), rel=1e-9, abs=1e-15), (focal, name)
    with pytest.raises(InputError, match="sensor's width"):
        fov.at(20.0, key="focal_mm")
    # with the width, the field-of-view law takes millimetres too
    fov.sensor_width_mm = SENSOR_MM
    assert fov.at(20.0, key="focal_mm").k1 == pytest.approx(mm.at(20.0).k1, rel=1e-9)


def test_keyed_files_round_trip_and_bad_keys_are_named(tmp_path):
    f, k1, xc, yc = paper_samples()
    cal = Calibration((720, 576), fit_zoom_law(f / SENSOR_MM, k1, xc, yc, key="hfov_deg"), sensor_width_mm=6.2)
    cal.save(tmp_path / "fov.json")
    text = (tmp_path / "fov.json").read_text()
    assert '"zoom_key": "hfov_deg"' in text and '"sensor_width_mm": 6.2' in text and '"range"' in text
    back = Calibration.load(tmp_path / "fov.json")
    assert back.zoom_key == "hfov_deg" and back.sensor_width_mm == 6.2
    assert back.at(30.0).k1 == cal.at(30.0).k1
    assert back.law.describe_range() == "5.496-60.69 deg hfov"
    with pytest.warns(UserWarning, match="field of view 2 deg hfov is outside the calibrated range 5.496-60.69"):
        back.at(2.0)
    for field, value, message in (("zoom_key", "focal", "zoom_key must be one of focal_mm, hfov_deg, zoom"),
                                  ("sensor_width_mm", -3, "is not a sensor width in mm")):
        bad = dict(cal.to_dict(), **{field: value})
        with pytest.raises(InputError, match=message):
            Calibration.from_dict(bad)


def test_a_law_keyed_by_zoom_position_from_0():
    z = np.linspace(0.0, 1.0, 7)
    f = 4.1 * (50 / 4.1) ** z                 # a zoom whose position is the log of the focal length
    law = fit_zoom_law(z, PAPER_LAW.k1(f), PAPER_LAW.xc(f), PAPER_LAW.yc(f), key="zoom")
    assert all("1/f" not in c and c not in ("rational", "paper") for c in law.choices.values())
    cal = Calibration((720, 576), law)
    assert cal.at(0.0).k1 == pytest.approx(PAPER_LAW.k1(4.1), rel=0.05)
    d = cal.to_dict()
    assert Calibration.from_dict(d).at(0.5).k1 == cal.at(0.5).k1
    with pytest.raises(InputError, match="no fixed relation"):
        cal.at(20.0, key="focal_mm")
    with pytest.raises(InputError, match="takes table or auto"):
        fit_zoom_law(z, PAPER_LAW.k1(f), PAPER_LAW.xc(f), PAPER_LAW.yc(f), key="zoom", kind="rational")


def test_readings_as_users_write_them(tmp_path):
    assert ConstantFocal("24mm").focal_mm == 24 and ConstantFocal("hfov=33.5").zoom_key == "hfov_deg"
    assert ConstantFocal("zoom=0").zoom_key == "zoom"
    for text, message in (("hfov=200", "between 0 and 180"), ("fov=3", "not a zoom key"), ("abc", "not a number")):
        with pytest.raises(InputError, match=message):
            ConstantFocal(text)
    items = templates_from(["a.png@24", "b.png@hfov=33.5", "c.png@zoom=0.42"])
    assert [r for _, _, r in items] == [("focal_mm", 24.0), ("hfov_deg", 33.5), ("zoom", 0.42)]
    (tmp_path / "log.csv").write_text("time_s,hfov_deg\n0,60\n1,10\n")
    log = read_focal_log(tmp_path / "log.csv")
    assert log.zoom_key == "hfov_deg"
    # between entries the field of view follows the focal length evenly (the law's variable)
    mid = log.at(0, 0.5)
    assert 1 / math.tan(math.radians(mid) / 2) == pytest.approx(
        (1 / math.tan(math.radians(30)) + 1 / math.tan(math.radians(5))) / 2)
    from zoomcorr.calib.calibrate import calibrate_templates
    with pytest.raises(InputError, match="different zoom keys"):
        calibrate_templates([("a", np.zeros((8, 8)), 24.0), ("b", np.zeros((8, 8)), ("hfov_deg", 30.0))])


def test_the_cli_reads_a_field_of_view_for_an_image(tmp_path):
    from zoomcorr.demo import sample_path
    f, k1, xc, yc = paper_samples()
    Calibration((720, 576), fit_zoom_law(f / SENSOR_MM, k1, xc, yc, key="hfov_deg")).save(tmp_path / "fov.json")
    r = run("correct", sample_path(), "-o", tmp_path / "out.png", "--calib", tmp_path / "fov.json", "--crop",
            "center", "--focal", "hfov=40")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = run("correct", sample_path(), "-o", tmp_path / "out2.png", "--calib", tmp_path / "fov.json", "--crop",
            "center", "--focal", "5")
    assert r.returncode == 2 and "sensor's width" in r.stderr


# -- telemetry-parser's output -------------------------------------------------------------------------

def test_lens_metadata_samples_map_to_frames():
    samples = [{"Lens": {"FocalLength": 24.0 + i, "IrisFNumber": 2.8}, "Imager": {"Exposure": 0.01}}
               for i in range(50)]
    samples[7] = {"Imager": {"Exposure": 0.01}}                   # a frame without lens metadata
    log = from_samples(samples, frames=50, duration_s=2.0)
    assert log.key == "frame" and log.at(10, 0.0) == 34.0 and log.at(7, 0.0) == pytest.approx(31.0)
    assert log.uncovered() is None
    spread = from_samples(samples[:25], frames=50, duration_s=2.0)
    assert spread.key == "time_s" and "spread evenly" in spread.uncovered()
    with pytest.raises(InputError, match="strict"):
        from_samples(samples[:25], frames=50, duration_s=2.0, strict=True)
    with pytest.raises(InputError, match="no per-frame focal length .* Gyroscope"):
        from_samples([{"Gyroscope": {"Data": [{"t": 0.0, "x": 1.0}]}}], frames=1)


def test_telemetry_parser_output_without_a_lens_is_refused_clearly(tmp_path):
    tp = pytest.importorskip("telemetry_parser")
    log = tmp_path / "imu.gcsv"
    log.write_text("GYROFLOW IMU LOG\nversion,1.3\nid,test\norientation,XYZ\ntscale,0.001\ngscale,1\nascale,1\n"
                   "t,gx,gy,gz,ax,ay,az\n0,1,2,3,0,0,1\n10,4,5,6,1,0,0\n")
    samples = tp.Parser(str(log)).telemetry()
    with pytest.raises(InputError, match="no per-frame focal length"):
        from_samples(samples, frames=2)


def test_calibrate_from_templates_tagged_by_field_of_view(tmp_path):
    """The same four chessboards tagged @F (mm) and @hfov=...: the two calibrations correct alike."""
    import cv2
    from zoomcorr.calib.synth import chessboard, render_distorted

    def board(x, y):
        return chessboard(x, y, square=36)

    mm_args, fov_args = [], []
    for f in (4.1, 7.8, 19.2, 43.0):
        p = tmp_path / f"t{f}.png"
        cv2.imwrite(str(p), render_distorted(board, PAPER_LAW.at(f), 720, 576, noise=1.0))
        mm_args.append(f"{p}@{f}")
        fov_args.append(f"{p}@hfov={hfov_of(f)!r}")
    for args, out in ((mm_args, "mm.json"), (fov_args, "fov.json")):
        r = run("calibrate", *args, "-o", tmp_path / out, "--sensor-width", SENSOR_MM, "-q")
        assert r.returncode == 0, r.stderr
    mm, fov = Calibration.load(tmp_path / "mm.json"), Calibration.load(tmp_path / "fov.json")
    assert fov.zoom_key == "hfov_deg" and fov.sensor_width_mm == SENSOR_MM and "hfov_deg" in fov.samples[0]
    assert "deg hfov" in r.stdout, r.stdout
    for f in (4.5, 9.0, 30.0):
        a, b = mm.at(f), fov.at(hfov_of(f))
        assert (b.k1, b.k2, b.xc, b.yc) == pytest.approx((a.k1, a.k2, a.xc, a.yc), rel=1e-9), f
        assert fov.at(f, key="focal_mm").k1 == pytest.approx(a.k1, rel=1e-9)
