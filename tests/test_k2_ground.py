"""The second coefficient on the ground side: zoom laws, the calibration file, importers,
export for OpenCV users, the command line."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import lensfun_xml
from zoomcorr.calib.importers import (
    fit_division,
    import_lensfun,
    import_opencv,
    lensfun_model_for,
    opencv_model_for,
)
from zoomcorr.calib.zoomfit import fit_zoom_law
from zoomcorr.host.calibration import SCHEMA_VERSION, Calibration
from zoomcorr.host.zoomlaw import PAPER_LAW

from zoomcorr import Corrector, DivisionModel, InputError

EXE = str(Path(sys.executable).parent / "zoomcorr")
F = np.array([4.0, 6.0, 9.0, 14.0, 20.0, 30.0, 45.0])
R = np.hypot(359.5, 287.5)


def k2_samples():
    """A lens whose k1 and k2 both follow 1/f."""
    k1 = -0.5 / R ** 2 * (4.0 / F) + 0.02 / R ** 2
    k2 = 0.15 / R ** 4 * (4.0 / F) ** 2
    return F, k1, np.full(len(F), 360.0), np.full(len(F), 288.0), k2


@pytest.mark.parametrize("kind", ["table", "inverse", "rational", "auto"])
def test_law_carries_k2(kind):
    f, k1, xc, yc, k2 = k2_samples()
    law = fit_zoom_law(f, k1, xc, yc, kind=kind, k2=k2)
    assert "k2" in law.choices
    for fi, a, b in zip(f, k1, k2):
        m = law.at(fi)
        assert m.k2 == pytest.approx(b, rel=0.05)
        if kind != "rational":   # a / (f + b)^2 + c is not a / f + c
            assert m.k1 == pytest.approx(a, rel=0.05, abs=1e-9)
    # between samples the 1/f forms follow the generating curve
    if kind in ("inverse", "auto"):
        assert law.at(11.0).k2 == pytest.approx(0.15 / R ** 4 * (4 / 11.0) ** 2, rel=0.03)


def test_law_without_k2_is_zero():
    f, k1, xc, yc, _ = k2_samples()
    law = fit_zoom_law(f, k1, xc, yc)
    assert law.choices["k2"] == "zero" and law.at(10.0).k2 == 0.0


def test_file_version_2_round_trip(tmp_path):
    f, k1, xc, yc, k2 = k2_samples()
    samples = [{"focal_mm": float(a), "k1": float(b), "k2": float(c), "xc": 360.0, "yc": 288.0, "confident": True}
               for a, b, c in zip(f, k1, k2)]
    cal = Calibration((720, 576), fit_zoom_law(f, k1, xc, yc, k2=k2), samples)
    p = cal.save(tmp_path / "lens.json")
    d = json.loads(p.read_text())
    assert d["schema_version"] == SCHEMA_VERSION == 2 and "k2" in d["law"] and "k2" in d["samples"][0]
    back = Calibration.load(p)
    for fm in (4.0, 11.0, 45.0):
        assert back.at(fm) == cal.at(fm) and back.at(fm).k2 != 0


def test_version_1_file_loads_with_k2_zero(tmp_path):
    d = Calibration.paper_camera().to_dict()
    d["schema_version"] = 1
    del d["law"]["k2"]
    d["samples"] = [{"focal_mm": 4.1, "k1": -3e-7, "xc": 336.0, "yc": 317.0}]
    p = tmp_path / "old.json"
    p.write_text(json.dumps(d))
    cal = Calibration.load(p)
    assert cal.at(5.0) == PAPER_LAW.at(5.0) and cal.at(5.0).k2 == 0.0
    assert cal.samples[0]["k2"] == 0.0


def test_saved_file_gets_the_umask_mode(tmp_path):
    old = os.umask(0o022)
    try:
        p = Calibration.paper_camera().save(tmp_path / "lens.json")
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644


# -- importers -------------------------------------------------------------------------------

def test_fit_division_recovers_a_division_model():
    m = DivisionModel(-0.4 / R ** 2, 359.5, 287.5, k2=0.1 / R ** 4)
    rd = np.linspace(0, R, 500)
    ru = rd / m.denominator(rd * rd)
    k1, k2, err = fit_division(rd, ru, "k1k2", scale_free=False)
    assert k1 == pytest.approx(m.k1, rel=1e-6) and k2 == pytest.approx(m.k2, rel=1e-5) and err < 1e-6
    _, k2_one, err_one = fit_division(rd, ru, "k1")
    assert k2_one == 0 and err_one > 100 * err


def test_lensfun_two_parameters_fit_better():
    """A ptlens profile with a real lens's coefficients (lensfun's Canon PowerShot S1 IS wide end)."""
    params = {"a": 0.020538, "b": -0.050896, "c": 0.0}
    one, e1 = lensfun_model_for("ptlens", params, 1920, 1080, "k1")
    two, e2 = lensfun_model_for("ptlens", params, 1920, 1080, "k1k2")
    best, eb = lensfun_model_for("ptlens", params, 1920, 1080)
    assert one.k2 == 0 and two.k2 != 0 and e2 < 0.5 * e1
    assert best == two and eb == e2
    two.check_domain(1920, 1080)


XML = lensfun_xml(("ptlens", 4, {"a": 0.02, "b": -0.06, "c": 0.0}), ("ptlens", 8, {"a": 0.01, "b": -0.03, "c": 0.0}),
                 ("poly5", 16, {"k1": -0.005, "k2": 0.001}), ("poly3", 32, {"k1": 0.004}),
                 ("poly3", 48, {"k1": 0.006}))


def test_import_lensfun_records_residuals(tmp_path):
    db = tmp_path / "db.xml"
    db.write_text(XML)
    cal = import_lensfun("testar", 1920, 1080, db=str(db))
    assert all(s["fit_residual_px"] >= 0 for s in cal.samples)
    assert cal.samples[0]["model"] == "k1k2" and cal.at(4.0).k2 != 0
    one = import_lensfun("testar", 1920, 1080, db=str(db), parameters="k1")
    assert all(s["k2"] == 0 for s in one.samples)
    assert cal.samples[0]["fit_residual_px"] < one.samples[0]["fit_residual_px"]
    r = subprocess.run([EXE, "import-lensfun", "Testar", "--size", "1920x1080", "--db", str(db), "--model", "k1k2",
                        "-o", str(tmp_path / "lens.json")], capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "fit residual" in r.stdout


def write_opencv(path, K, D, size=(1280, 720), names=("camera_matrix", "distortion_coefficients")):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write(names[0], np.asarray(K, float))
    fs.write(names[1], np.asarray(D, float).reshape(1, -1))
    fs.release()


def test_import_opencv_several_focal_lengths(tmp_path):
    items = []
    for i, (f, k1b, k2b) in enumerate([(4.0, -0.30, 0.10), (8.0, -0.15, 0.03), (16.0, -0.05, 0.0),
                                       (32.0, 0.02, 0.0)]):
        p = tmp_path / f"cam{f}.yaml"
        fpx = 900.0 * f / 4.0
        names = ("K", "D") if i % 2 else ("camera_matrix", "distortion_coefficients")
        write_opencv(p, [[fpx, 0, 641.0], [0, fpx, 358.0], [0, 0, 1]], [k1b, k2b, 0, 0, 0], names=names)
        items.append((p, f))
    cal = import_opencv(items)
    assert [s["focal_mm"] for s in cal.samples] == [4.0, 8.0, 16.0, 32.0]
    assert cal.samples[0]["model"] == "k1k2"
    # the division model reproduces OpenCV's undistortion of the first file within its residual
    K = np.array([[900.0, 0, 641.0], [0, 900.0, 358.0], [0, 0, 1]])
    pts = np.array([[20.0, 20.0], [1200.0, 700.0], [640.0, 30.0], [100.0, 400.0]])
    und = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, np.array([-0.3, 0.1, 0, 0, 0.0]), P=K).reshape(-1, 2)
    m = cal.at(4.0)
    err = np.abs(m.undistort_points(pts) - und).max()
    assert err < max(2 * cal.samples[0]["fit_residual_px"], 0.05), err
    r = subprocess.run([EXE, "import-opencv", *[f"{p}@{f}" for p, f in items], "-o", str(tmp_path / "l.json")],
                       capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    with pytest.raises(InputError, match="at least 3"):
        import_opencv(items[:2])


def test_opencv_brown_to_division_residual_is_measured():
    K = np.array([[900.0, 0, 960.0], [0, 900.0, 540.0], [0, 0, 1]])
    _, e1 = opencv_model_for(K, np.array([-0.25, 0.07, 0, 0, 0]), 1920, 1080, "k1")
    m2, e2 = opencv_model_for(K, np.array([-0.25, 0.07, 0, 0, 0]), 1920, 1080, "k1k2")
    assert e2 < e1 and m2.k2 != 0


# -- export ----------------------------------------------------------------------------------

def k2_calibration():
    f, k1, xc, yc, k2 = k2_samples()
    return Calibration((720, 576), fit_zoom_law(f, k1, xc, yc, k2=k2), [])


def test_remap_maps_give_the_corrector_output():
    from zoomcorr.host.imageio import read_image

    from zoomcorr.demo import sample_path

    img = cv2.resize(read_image(sample_path()), (720, 576))
    cal = k2_calibration()
    mx, my = cal.remap_maps(6.0)
    ref = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    got = Corrector(img.shape, img.dtype)(img, cal.at(6.0))
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert diff.max() <= 1 and diff.mean() < 0.01
    # another resolution of the same aspect: the model scaled
    mx2, _ = cal.remap_maps(6.0, size=(1440, 1152))
    assert mx2.shape == (1152, 1440)
    m2, _ = cal.model_at(6.0, (1440, 1152))
    p = np.array([[10.0, 20.0], [700.0, 560.0], [355.0, 300.0]])
    p2 = (p + 0.5) * 2 - 0.5   # the same points at twice the resolution (pixel centres)
    np.testing.assert_allclose(m2.undistort_points(p2), (cal.at(6.0).undistort_points(p) + 0.5) * 2 - 0.5,
                               atol=1e-9)
    with pytest.raises(InputError, match="aspect"):
        cal.remap_maps(6.0, size=(1920, 1080))


def test_export_opencv(tmp_path):
    cal = k2_calibration()
    cal.save(tmp_path / "lens.json")
    out = tmp_path / "cam.yaml"
    r = subprocess.run([EXE, "export-opencv", str(tmp_path / "lens.json"), "--focal", "6", "-o", str(out)],
                       capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    K, D, err = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat(), \
        fs.getNode("max_error_px").real()
    fs.release()
    assert K.shape == (3, 3) and D.size == 5 and 0 <= err < 0.5
    # OpenCV's undistortion with them is the calibration's, within the recorded error
    mx, my = cv2.initUndistortRectifyMap(K, D, None, K, (720, 576), cv2.CV_32FC1)
    ox, oy = cal.remap_maps(6.0)
    ok = (ox >= 0) & (oy >= 0)
    assert np.hypot(mx - ox, my - oy)[ok].max() <= err + 1e-4


# -- command line ----------------------------------------------------------------------------

def test_correct_with_k2_and_conflicting_options(tmp_path):
    from zoomcorr.host.imageio import read_image

    from zoomcorr.demo import sample_path

    src = tmp_path / "in.png"
    img = read_image(sample_path())
    cv2.imwrite(str(src), img)
    h, w = img.shape[:2]
    r = subprocess.run([EXE, "correct", str(src), "-o", str(tmp_path / "out.png"), "--k1", "-1e-6",
                        "--k2", "5e-13"], capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    want = Corrector(img.shape, img.dtype)(img, DivisionModel(-1e-6, (w - 1) / 2, (h - 1) / 2, 5e-13))
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "out.png")), want)
    Calibration.paper_camera().save(tmp_path / "lens.json")
    r = subprocess.run([EXE, "correct", str(src), "-o", str(tmp_path / "o2.png"), "--k1", "-1e-6", "--calib",
                        str(tmp_path / "lens.json"), "--focal", "5"],
                       capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 2 and "--k1 and --calib both" in r.stderr
    r = subprocess.run([EXE, "correct", str(src), "-o", str(tmp_path / "o3.png"), "--k1", "-3e-6",
                        "--k2", "-4e-12"], capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 2 and "outside the model's domain" in r.stderr


def test_polynomial_leave_one_out_in_closed_form():
    from zoomcorr.calib.zoomfit import leave_one_out, poly, poly_leave_one_out

    rng = np.random.default_rng(4)
    f = np.sort(rng.uniform(3, 60, 15))
    v = 1e-7 / f + 2e-9 + rng.normal(0, 1e-10, 15)
    w = rng.uniform(0.5, 2, 15)
    for degree, variable in [(1, "f"), (2, "1/f"), (3, "1/f")]:
        for ends in (False, True):
            for wt in (None, w):
                slow = leave_one_out(f, v, lambda a, b, c=None, d=degree, x=variable: poly(a, b, d, x, c), wt, ends)
                fast = poly_leave_one_out(f, v, degree, variable, wt, ends)
                np.testing.assert_allclose(np.abs(fast), np.abs(slow), rtol=1e-6, atol=1e-20)


def test_fit_of_300_samples_is_quick():
    import time

    f = np.linspace(4, 120, 300)
    k1 = -0.5 / R ** 2 * (4 / f) + 0.03 / R ** 2
    t0 = time.perf_counter()
    law = fit_zoom_law(f, k1, np.full(300, 360.0), np.full(300, 288.0), k2=0.1 / R ** 4 * (4 / f) ** 2)
    assert time.perf_counter() - t0 < 5   # 0.07 s here; the figure is measured in perf/zoom_calib_bench
    assert law.at(50.0).k1 == pytest.approx(-0.5 / R ** 2 * (4 / 50) + 0.03 / R ** 2, rel=1e-3)


def test_benchmarks_run_on_a_small_database(tmp_path):
    """The model, zoom-law and estimation benchmarks end to end on a one-lens database."""
    db = tmp_path / "db.xml"
    db.write_text(XML)
    for module, extra in [("model_bench", []), ("lensfun_bench", []), ("estimation_bench", ["--quick"])]:
        out = tmp_path / f"{module}.json"
        r = subprocess.run([sys.executable, "-m", f"zoomcorr.perf.{module}", "--db", str(db), "-o", str(out),
                            *extra], capture_output=True, text=True, check=False, timeout=600)
        assert r.returncode == 0, (module, r.stderr[-2000:])
        data = json.loads(out.read_text())
        assert out.with_suffix(".png").stat().st_size > 1000
        if module == "model_bench":
            t = data["table"]["1920x1080"]
            assert t["profiles"] == 5 and t["k1k2"]["median_px"] <= t["k1"]["median_px"]
        elif module == "lensfun_bench":
            assert data["lenses"] == 1 and data["summary"]["all but one"]["auto"]["cases"] == 3
        else:
            s = data["summary"]["1920x1080"]
            assert s["cases"] == 2 and s["median_rms_px"] < s["median_raw_px"]
