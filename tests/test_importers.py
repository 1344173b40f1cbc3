"""Importers: lensfun XML and OpenCV calibrations to the division model."""

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import lensfun_xml
from zoomcorr.calib.importers import (
    division_k1_for,
    import_lensfun,
    import_opencv,
    lensfun_forward,
)
from zoomcorr.host.calibration import Calibration

from zoomcorr import InputError

EXE = str(Path(sys.executable).parent / "zoomcorr")

XML = lensfun_xml(("ptlens", 4, {"a": 0.01, "b": -0.05, "c": 0.0}), ("poly3", 8, {"k1": -0.02}),
                 ("poly5", 16, {"k1": -0.005, "k2": 0.0}), ("poly3", 32, {"k1": 0.004}),
                 ("poly3", 48, {"k1": 0.006}))


def test_division_fit_of_a_lensfun_model():
    """The conversion error is the division model's limit: small against the distortion itself."""
    w, h = 720, 576
    k1, err = division_k1_for("poly3", {"k1": -0.01}, w, h)
    rd = np.hypot(359.5, 287.5)
    displacement = abs(rd / (1 + k1 * rd ** 2) - rd)
    assert k1 < 0 and err < 0.2 * displacement
    # the sign follows the lensfun convention: barrel (k1 < 0 in poly3) -> barrel
    assert division_k1_for("poly3", {"k1": 0.01}, w, h)[0] > 0


def test_lensfun_forward_models():
    ru = np.linspace(0, 1.5, 7)
    np.testing.assert_allclose(lensfun_forward("poly3", {"k1": 0.0}, ru), ru)
    np.testing.assert_allclose(lensfun_forward("ptlens", {"a": 0, "b": 0, "c": 0}, ru), ru)
    with pytest.raises(InputError, match="unknown lensfun distortion model"):
        lensfun_forward("fov1", {}, ru)


def test_import_lensfun(tmp_path):
    db = tmp_path / "db.xml"
    db.write_text(XML)
    cal = import_lensfun("testar zoomar", 720, 576, db=str(db))
    assert [s["focal_mm"] for s in cal.samples] == [4, 8, 16, 32, 48]
    assert cal.samples[0]["k1"] < 0 < cal.samples[-1]["k1"]
    assert cal.law.focal_range_mm == (4.0, 48.0)
    with pytest.raises(InputError, match="no lens matching"):
        import_lensfun("nikon", 720, 576, db=str(db))
    r = subprocess.run([EXE, "import-lensfun", "Testar Zoomar", "--size", "720x576", "--db", str(db),
                        "-o", str(tmp_path / "lens.json")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert Calibration.load(tmp_path / "lens.json").frame_size == (720, 576)


def test_import_lensfun_with_many_focal_lengths_takes_the_spline_halfway_to_the_form(tmp_path):
    """With 7 focal lengths the imported law is fit_zoom_law's auto: the correction spline through
    points halfway between each profile's (k1, k2) and the form leave-one-out picks (on lensfun's lenses,
    all but one given, as close as the spline through the profiles at the median and closer at p90)."""
    from zoomcorr.calib.zoomfit import joint_loo_forms

    focals = (4, 6, 9, 14, 21, 32, 48)
    db = tmp_path / "db.xml"
    db.write_text(lensfun_xml(*(("poly3", f, {"k1": -0.03 + 0.0008 * f + 0.0002 * (f % 5)}) for f in focals)))
    cal = import_lensfun("testar zoomar", 720, 576, db=str(db))
    assert cal.law.choices["k1"].startswith("correction spline(1/f) halfway to "), cal.law.choices
    f = np.array([s["focal_mm"] for s in cal.samples])
    k1, k2 = (np.array([s[k] for s in cal.samples]) for k in ("k1", "k2"))
    (c1, _), (c2, _) = joint_loo_forms(f, k1, k2, True, np.hypot(720, 576) / 2)
    for fi, a, b in zip(f, k1, k2):
        m = cal.law.at(fi)
        assert m.k1 == pytest.approx((a + float(c1(fi))) / 2, rel=1e-6, abs=1e-15)
        assert m.k2 == pytest.approx((b + float(c2(fi))) / 2, rel=1e-6, abs=1e-20)
    table = import_lensfun("testar zoomar", 720, 576, db=str(db), kind="table")
    assert table.law.choices["k1"] == "table"


def test_import_opencv(tmp_path):
    p = tmp_path / "cam.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 720)
    fs.write("image_height", 576)
    fs.write("camera_matrix", np.array([[700.0, 0, 355.0], [0, 700.0, 290.0], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.2, 0.0, 0.0, 0.0, 0.0]]))
    fs.release()
    cal = import_opencv(p, 6.0)
    s = cal.samples[0]
    assert s["k1"] < 0 and (s["xc"], s["yc"]) == (355.0, 290.0)
    # the division model reproduces the Brown model's undistortion over the frame within a pixel
    m = cal.at(6.0)
    pts = np.array([[10.0, 10.0], [700.0, 560.0], [360.0, 20.0]])
    K = np.array([[700.0, 0, 355.0], [0, 700.0, 290.0], [0, 0, 1]])
    und = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, np.array([-0.2, 0, 0, 0, 0.0]), P=K).reshape(-1, 2)
    err = np.abs(m.undistort_points(pts) - und).max()
    assert err < 0.2 * np.abs(und - pts).max()  # the division model's limit against Brown's
    r = subprocess.run([EXE, "import-opencv", str(p), "--focal", "6", "-o", str(tmp_path / "l.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nfoo: 1\n")
    r = subprocess.run([EXE, "import-opencv", str(bad), "--focal", "6", "-o", str(tmp_path / "m.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "camera_matrix" in r.stderr


def test_several_matching_lenses_are_named(tmp_path):
    """A name that several lenses match: the one taken and the others in one warning line; an exact
    name takes its lens without a word."""
    import warnings

    one = XML.split("<lens>")[1].split("</lens>")[0]
    two = one.replace("Zoomar 4-48mm", "Zoomar 4-48mm II").replace('focal="48"', 'focal="40"')
    (tmp_path / "db.xml").write_text(f'<lensdatabase version="1">\n  <lens>{one}</lens>\n  <lens>{two}</lens>\n'
                                     "</lensdatabase>\n")
    with pytest.warns(RuntimeWarning, match=r"2 lenses match 'testar zoomar': took .*the others: .*Zoomar"):
        import_lensfun("testar zoomar", 720, 576, db=str(tmp_path / "db.xml"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cal = import_lensfun("Testar Zoomar 4-48mm II", 720, 576, db=str(tmp_path / "db.xml"))
    assert cal.law.focal_range_mm == (4.0, 40.0)
