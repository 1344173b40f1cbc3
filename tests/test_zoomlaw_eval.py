"""Evaluating zoom laws per frame; the paper's law against the test vectors of docs/paper-errata.md."""

import json
import warnings

import numpy as np
import pytest

from zoomcorr import InputError
from zoomcorr.host.zoomlaw import (PAPER_FRAME_SIZE, PAPER_LAW, FocalRangeWarning, Table, ZoomLaw,
                                   Polynomial)


# docs/paper-errata.md, "Test vectors" (eqs. 15-17, eq. 17 corrected)
@pytest.mark.parametrize("f,k1,xc,yc", [
    (3.6, -3.084e-7, 335.73, 318.35),
    (5.0, -2.422e-7, 336.92, 316.50),
    (9.9, -8.32e-8, 341.09, 310.04),
    (40.0, 4.648e-8, 366.68, 270.36),
])
def test_paper_law_vectors(f, k1, xc, yc):
    m = PAPER_LAW.at(f)
    assert m.k1 == pytest.approx(k1, rel=2e-3)
    assert m.xc == pytest.approx(xc, abs=0.01) and m.yc == pytest.approx(yc, abs=0.01)
    m.check_domain(*PAPER_FRAME_SIZE)


def test_paper_law_changes_sign_near_18mm():
    """Fig. 7(a): barrel from 3 to about 18 mm, pincushion above."""
    assert PAPER_LAW.at(17.0).k1 < 0 < PAPER_LAW.at(20.0).k1


def test_outside_range_holds_the_end_and_warns():
    with pytest.warns(FocalRangeWarning, match="outside the calibrated range 3-50 mm"):
        m = PAPER_LAW.at(80.0)
    assert m == PAPER_LAW.at(50.0)
    with pytest.raises(InputError, match="focal length 1 mm is outside"):
        PAPER_LAW.at(1.0, strict=True)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "x"])
def test_bad_focal(bad):
    with pytest.raises(InputError, match="focal length"):
        PAPER_LAW.at(bad)


def test_dict_round_trip():
    law2 = ZoomLaw.from_dict(json.loads(json.dumps(PAPER_LAW.to_dict())))
    for f in np.linspace(3, 50, 31):
        assert law2.at(f) == PAPER_LAW.at(f)


def test_table_is_linear_between_samples():
    law = ZoomLaw(Table((4.0, 8.0), (-2e-7, -1e-7)), Polynomial((360.0,)), Polynomial((288.0,)), (4.0, 8.0))
    assert law.at(6.0).k1 == pytest.approx(-1.5e-7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        law.at(4.0), law.at(8.0)


@pytest.mark.parametrize("d,match", [
    ({"k1": {"kind": "bspline"}, "xc": {}, "yc": {}, "focal_range_mm": [3, 50]}, "unknown curve kind 'bspline'"),
    ({"k1": {"kind": "spline"}, "xc": {}, "yc": {}, "focal_range_mm": [3, 50]}, "malformed spline"),
    ({"xc": {}, "yc": {}, "focal_range_mm": [3, 50]}, "misses the curve 'k1'"),
    ({"k1": {"kind": "rational", "a": 1}, "xc": {"kind": "polynomial", "coeffs": [1]},
      "yc": {"kind": "polynomial", "coeffs": [1]}, "focal_range_mm": [3, 50]}, "malformed rational"),
    ({"focal_range_mm": [50, 3]}, "0 < low <= high"),
    ([], "must be an object"),
])
def test_bad_law_dicts(d, match):
    with pytest.raises(InputError, match=match):
        ZoomLaw.from_dict(d)


def _calibration_file(tmp_path, law_changes):
    from zoomcorr import Calibration

    d = Calibration.paper_camera().to_dict()
    law_changes(d["law"])
    path = tmp_path / "lens.json"
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize("change,field,expected", [
    (lambda law: law["k1"]["above"].update(a=1e300), "law at", "outside the model's domain"),
    (lambda law: law["xc"].update(coeffs=[float("nan"), 332.0]), "law.xc.coeffs", "expected a finite number"),
    (lambda law: law["yc"].update(coeffs=[0.0, 5000.0]), "law at", "outside"),
    (lambda law: law.update(k1={"kind": "polynomial", "coeffs": [-1e-5]}), "law at", "domain"),
], ids=["huge-coefficient", "nan-coefficient", "centre-off-frame", "k1-beyond-domain"])
def test_a_calibration_is_checked_at_load(tmp_path, change, field, expected):
    """Every number finite and the law inside the model's domain over its range: one line naming the
    file, the field and what was expected (a coefficient of 1e300 once gave a ZeroDivisionError)."""
    from zoomcorr import Calibration

    path = _calibration_file(tmp_path, change)
    with pytest.raises(InputError) as info:
        Calibration.load(path)
    msg = str(info.value)
    assert "lens.json" in msg and field in msg and expected in msg and "\n" not in msg, msg
