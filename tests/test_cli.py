"""The command line, end to end, as a user runs it (the installed console script)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from zoomcorr import Corrector, DivisionModel
from zoomcorr.demo import SAMPLE_K1, sample_path
from zoomcorr.host.imageio import read_image

EXE = shutil.which("zoomcorr", path=str(Path(sys.executable).parent))


def run(*args, cwd=None):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_console_script_installed():
    assert EXE, "the zoomcorr console script is not installed beside this Python"


@pytest.mark.parametrize("cmd", [[], ["info"], ["correct"], ["demo"], ["pipe"], ["batch"], ["gst-plugin-path"]])
def test_help(cmd):
    r = run(*cmd, "--help")
    assert r.returncode == 0 and "usage: zoomcorr" in r.stdout


def test_a_reader_that_stops_early_is_no_error():
    """zoomcorr ... | head: the pipe closed before the output is written ends quietly (141, as a shell's SIGPIPE)."""
    p = subprocess.Popen([EXE, "gst-plugin-path"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141 and err == ""


def test_info_lists_devices():
    r = run("info")
    assert r.returncode == 0, r.stderr
    assert "platform 0:" in r.stdout and "chosen:" in r.stdout
    assert "corrector on it (uint8 BGR): tuned kernel" in r.stdout and "vector gathers" in r.stdout
    assert "CPU: " in r.stdout and "vector ISA" in r.stdout and "tuning cache: " in r.stdout


def test_gathers_switch(monkeypatch):
    from zoomcorr.host.corrector import gathers_in_use

    monkeypatch.setenv("ZOOMCORR_GATHER", "0")
    assert gathers_in_use() is False


@pytest.mark.parametrize("suffix", [".png", ".tif", ".jpg"])
def test_correct_writes_the_kernel_result(tmp_path, suffix):
    src = tmp_path / "in.png"
    shutil.copy(sample_path(), tmp_path / "in.jpg")
    img = read_image(tmp_path / "in.jpg")
    import cv2
    cv2.imwrite(str(src), img)
    out = tmp_path / f"out{suffix}"
    r = run("correct", src, "-o", out, "--k1", SAMPLE_K1, "--center", "535.5,355.5")
    assert r.returncode == 0, r.stderr
    got = read_image(out)
    want = Corrector(img.shape, img.dtype)(img, DivisionModel(SAMPLE_K1, 535.5, 355.5))
    if suffix == ".jpg":
        assert np.abs(got.astype(int) - want).mean() < 3
    else:
        np.testing.assert_array_equal(got, want)
    assert not [p for p in tmp_path.iterdir() if ".part" in p.name]


def test_correct_16bit_and_fits(tmp_path):
    import cv2
    img = (np.random.default_rng(0).random((50, 70)) * 60000).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    for fit in ("same", "full", "crop"):
        r = run("correct", tmp_path / "a.png", "-o", tmp_path / f"b_{fit}.png", "--k1", "-1e-4", "--fit", fit)
        assert r.returncode == 0, r.stderr
        out = read_image(tmp_path / f"b_{fit}.png")
        assert out.dtype == np.uint16
    assert read_image(tmp_path / "b_same.png").shape == (50, 70)
    assert read_image(tmp_path / "b_full.png").shape != (50, 70)


@pytest.mark.parametrize("args,match", [
    (["correct", "{missing}", "-o", "{out}", "--k1", "0"], "does not exist"),
    (["correct", "{bad}", "-o", "{out}", "--k1", "0"], "could not be decoded"),
    (["correct", "{img}", "-o", "{img}", "--k1", "0"], "is the input"),
    (["correct", "{img}", "-o", "{tmp}/nofolder/x.png", "--k1", "0"], "does not exist"),
    (["correct", "{img}", "-o", "{out}", "--k1", "1"], "outside the model's domain"),
    (["correct", "{img}", "-o", "{out}", "--k1", "nan"], "k1 must be finite"),
    (["correct", "{img}", "-o", "{tmp}/x.xyz", "--k1", "0"], "must end in one of"),
])
def test_correct_bad_input_is_one_line_exit_2(tmp_path, args, match):
    img = tmp_path / "img.jpg"
    shutil.copy(sample_path(), img)
    (tmp_path / "bad.png").write_bytes(b"not a png at all")
    before = img.read_bytes()
    subs = {"missing": tmp_path / "nope.png", "out": tmp_path / "out.png", "bad": tmp_path / "bad.png",
            "img": img, "tmp": tmp_path}
    r = run(*[a.format(**subs) for a in args])
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert img.read_bytes() == before
    assert not (tmp_path / "out.png").exists()


def test_bad_usage_exit_2():
    r = run("correct", "x.png")
    assert r.returncode == 2 and "required" in r.stderr
    r = run("correct", "x.png", "-o", "y.png", "--k1", "0", "--center", "12")
    assert r.returncode == 2 and "X,Y" in r.stderr


def test_demo(tmp_path):
    """The main job end to end: templates -> calibration -> flight -> corrected video and figures."""
    r = run("demo", "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 3 and "before_after.jpg" in lines[-1] and "grey levels" in lines[1]   # for a person
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    for name in summary["outputs"]:
        assert (tmp_path / "out" / name).stat().st_size > 100, name
    assert summary["samples_used"] == 7                  # fewer templates than the paper's nine,
    assert summary["law_max_difference_px"] < 0.3        # the law within 0.3 px of the built-in one
    assert summary["flight_mean_abs_error_grey"]["corrected"] < summary["flight_mean_abs_error_grey"]["uncorrected"] / 3
    assert summary["video"]["frames"] == summary["flight_frames"]


def test_bench_quick(tmp_path):
    """The benchmark's smoke mode runs and writes its JSON and plot."""
    out = tmp_path / "corrector.json"
    r = run("bench", "--quick", "--repeats", "2", "-o", out)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    row = data["results"]["720x576 gray"]
    for key in ("zoomcorr", "zoomcorr_k2", "zoomcorr_nogather", "zoomcorr_batch", "zoomcorr_device",
                "cv_remap_16sc2", "cv_remap_32fc1", "cv_initmap_remap", "cv_undistort", "numpy_twin"):
        assert row[key]["ms"] > 0
    assert data["environment"]["device"] and out.with_suffix(".png").stat().st_size > 1000


def test_public_names():
    import zoomcorr
    for name in ("DivisionModel", "Corrector", "Geometry", "Calibration", "ZoomLaw", "fit_zoom_law", "estimate"):
        assert hasattr(zoomcorr, name)
    cal = zoomcorr.Calibration.paper_camera()
    assert cal.at(5.0).k1 == pytest.approx(-2.422e-7, rel=1e-3)
