"""The GStreamer element, in gst-launch and between appsrc and appsink (skipped without GStreamer).

GStreamer's Python plugin loader embeds Debian's system Python; the element
imports zoomcorr from this test environment's site-packages through
PYTHONPATH, which works when both are the same Python minor version (the
compiled wheels match). Needs Debian's gstreamer1.0-tools,
gstreamer1.0-plugins-base, python3-gst-1.0 and gstreamer1.0-python3-plugin-loader.
"""

import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from zoomcorr.host.calibration import Calibration

from zoomcorr.gst import PLUGIN_PATH

SYSTEM_PYTHON = "/usr/bin/python3"
HERE = Path(__file__).resolve().parent


def _why_not():
    if shutil.which("gst-launch-1.0") is None or shutil.which("gst-inspect-1.0") is None:
        return "GStreamer's tools are absent (apt-get install gstreamer1.0-tools gstreamer1.0-plugins-base)"
    if not Path(SYSTEM_PYTHON).exists():
        return f"no system Python at {SYSTEM_PYTHON}"
    probe = subprocess.run([SYSTEM_PYTHON, "-c", ("import sys, gi; gi.require_version('GstBase', '1.0'); "
                            "from gi.repository import GstBase; print(sys.version_info[1])")],
                           capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        return "GStreamer's Python bindings are absent (apt-get install python3-gst-1.0)"
    if int(probe.stdout) != sys.version_info[1]:
        return (f"the system Python is 3.{probe.stdout.strip()}, these tests' 3.{sys.version_info[1]}: the "
                "element cannot import this environment's compiled packages")
    if subprocess.run(["gst-inspect-1.0", "python"], capture_output=True, check=False).returncode != 0:
        return "GStreamer's Python plugin loader is absent (apt-get install gstreamer1.0-python3-plugin-loader)"
    return None


WHY = _why_not()
pytestmark = pytest.mark.skipif(WHY is not None, reason=WHY or "")


@pytest.fixture
def env(tmp_path):
    import os
    return dict(os.environ, GST_PLUGIN_PATH=str(PLUGIN_PATH), PYTHONPATH=sysconfig.get_paths()["purelib"],
                GST_REGISTRY=str(tmp_path / "registry.bin"))


# A pipeline that fails on its first buffer ends in two error messages (the element's, then the
# source's "streaming stopped"); gst-launch-1.0 (1.22) then hung now and then (about 1 run in 30
# here, beside other work) with the sink waiting to preroll. With `async=false` the sink does not
# hold the state change (0 hangs in 60 runs): the pipelines that must fail end their sink with it.
FAILING_SINK = "fakesink async=false"


def launch(env, pipeline):
    return subprocess.run(["gst-launch-1.0", "-q", *pipeline.split()], capture_output=True, text=True, env=env,
                          timeout=120, check=False)


def test_inspect_lists_the_element_and_its_properties(env):
    r = subprocess.run(["gst-inspect-1.0", "zoomcorr"], capture_output=True, text=True, env=env, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr
    for prop in ("calib", "focal-mm", "k1", "k2", "center-x", "center-y", "fit", "fill"):
        assert f"  {prop} " in r.stdout, prop
    assert "BGRx" in r.stdout and "GRAY8" in r.stdout
    assert "changeable in NULL, READY, PAUSED or PLAYING state" in r.stdout
    assert "CRITICAL" not in r.stderr, r.stderr


@pytest.mark.parametrize("fmt", ["BGR", "RGB", "BGRx", "GRAY8"])
def test_gst_launch_runs(env, fmt):
    r = launch(env, f"videotestsrc num-buffers=20 ! video/x-raw,format={fmt},width=321,height=240 "
                    "! zoomcorr k1=-2e-6 ! fakesink")
    assert r.returncode == 0, r.stderr
    assert "CRITICAL" not in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("mode, fmt, width, height", [
    ("calib", "BGR", 360, 288), ("calib", "BGR", 362, 290), ("calib", "RGB", 360, 288), ("calib", "BGRx", 360, 288),
    ("calib", "GRAY8", 362, 290), ("fixed", "BGR", 362, 290), ("fixed", "GRAY8", 320, 240)])
def test_frames_equal_the_api_while_the_zoom_changes(env, tmp_path, mode, fmt, width, height):
    lens = tmp_path / "lens.json"
    Calibration.paper_camera().save(lens)
    r = subprocess.run([SYSTEM_PYTHON, str(HERE / "gst_frames.py"), str(lens) if mode == "calib" else "fixed", fmt,
                        str(width), str(height)],
                       capture_output=True, text=True, env=env, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert report["equal"] == [True] * 6, report
    assert report["pts"] == [i * 40_000_000 for i in range(6)]        # timestamps untouched
    assert "CRITICAL" not in r.stderr, r.stderr


def test_crop_of_the_calibrated_frame(env, tmp_path):
    """16:9 frames from the 5:4 calibrated sensor: refused without crop, corrected with crop=center."""
    lens = tmp_path / "lens.json"
    Calibration.paper_camera().save(lens)
    caps = "video/x-raw,format=BGR,width=640,height=360"
    r = launch(env, f"videotestsrc num-buffers=3 ! {caps} ! zoomcorr calib={lens} focal-mm=5 ! {FAILING_SINK}")
    assert r.returncode != 0 and "--crop X,Y,W,H or --crop center" in r.stderr
    r = launch(env, f"videotestsrc num-buffers=3 ! {caps} ! zoomcorr calib={lens} focal-mm=5 crop=center "
                    "! fakesink")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("props, message", [
    ("calib=/nonexistent/lens.json focal-mm=5", "zoomcorr: cannot read calibration '/nonexistent/lens.json'"),
    ("k1=0.9", "zoomcorr: k1 = 0.9 px^-2 is outside the model's domain"),
    ("calib={lens}", "zoomcorr: with calib, set focal-mm"),
    ("k1=-1e-6 fit=full", "zoomcorr: fit must be 'same' or 'crop'"),
    ("calib={lens} focal-mm=5 crop=1,2,3", "zoomcorr: crop must be X,Y,W,H"),
])
def test_errors_are_posted_as_one_line(env, tmp_path, props, message):
    lens = tmp_path / "lens.json"
    Calibration.paper_camera().save(lens)
    r = launch(env, "videotestsrc num-buffers=3 ! video/x-raw,format=BGR,width=360,height=288 "
                    f"! zoomcorr {props.format(lens=lens)} ! {FAILING_SINK}")
    assert r.returncode != 0
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_plugin_path_command(env):
    exe = shutil.which("zoomcorr", path=str(Path(sys.executable).parent))
    r = subprocess.run([exe, "gst-plugin-path"], capture_output=True, text=True, check=False)
    assert r.returncode == 0 and Path(r.stdout.strip()) == PLUGIN_PATH
    assert (PLUGIN_PATH / "python" / "zoomcorr_filter.py").is_file()


def test_a_focal_length_outside_the_range_is_one_warning(env, tmp_path):
    lens = tmp_path / "lens.json"
    Calibration.paper_camera().save(lens)
    pipeline = (f"videotestsrc num-buffers=5 ! video/x-raw,format=BGR,width=360,height=288 ! zoomcorr "
                f"calib={lens} focal-mm=100 ! fakesink")
    r = subprocess.run(["gst-launch-1.0", *pipeline.split()], capture_output=True, text=True, env=env, timeout=120,
                       check=False)                       # without -q: gst-launch prints the bus's warnings
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    warnings = [line for line in out.splitlines() if line.startswith("WARNING: from element")]
    assert len(warnings) == 1 and "outside the calibrated range 3-50 mm" in warnings[0], out


def _no_ts_decoding():
    for element, package in (("tsdemux", "gstreamer1.0-plugins-bad"), ("h264parse", "gstreamer1.0-plugins-bad"),
                             ("avdec_h264", "gstreamer1.0-libav")):
        if subprocess.run(["gst-inspect-1.0", element], capture_output=True, check=False).returncode != 0:
            return f"GStreamer has no {element} (apt-get install {package})"
    return None


def test_a_stanag_4609_stream_drives_the_zoom_through_the_klv_pad(env, tmp_path):
    """H.264 + ST 0601 KLV in an MPEG-TS: tsdemux's KLV into the element's klv pad, frames as the API's."""
    why = _no_ts_decoding()
    if why:
        pytest.skip(why)
    import math

    import numpy as np
    from zoomcorr.host import klv
    from zoomcorr.perf.clips import write_video

    w, h, n, fps = 240, 192, 24, 20
    rng = np.random.default_rng(3)
    base = (rng.random((h // 8, w // 8, 3)) * 255).astype(np.uint8).repeat(8, 0).repeat(8, 1)
    frames = [np.roll(base, 2 * i, axis=1) for i in range(n)]
    focal = [4 + 30 * k / 12 for k in range(14)]                   # KLV at 10 Hz, the zoom moving
    packets = [(k / 10, klv.encode({16: klv.fov_bytes(math.degrees(2 * math.atan(4.8 / (2 * f))))}))
               for k, f in enumerate(focal)]
    clip = tmp_path / "flight.ts"
    write_video(clip, frames, fps=fps, klv=packets)
    lens = tmp_path / "lens.json"
    cal = Calibration.paper_camera()
    cal.sensor_width_mm = 4.8
    cal.save(lens)
    r = subprocess.run([SYSTEM_PYTHON, str(HERE / "gst_klv_frames.py"), str(clip), str(lens)],
                       capture_output=True, text=True, env=env, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert report["frames"] == [n, n] and report["pts_kept"], report
    assert report["max"] <= 1 and report["mean"] < 0.01, report
    assert len(set(report["hfov"])) > n // 2                      # each frame at its own field of view
    assert "CRITICAL" not in r.stderr and "Traceback" not in r.stderr, r.stderr
