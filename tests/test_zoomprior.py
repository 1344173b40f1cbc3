"""The spline law, the prior learned from lensfun, the law's band and the next focal lengths to shoot."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from zoomcorr import InputError
from zoomcorr.calib import zoomprior as zp
from zoomcorr.calib.calibrate import band_report
from zoomcorr.calib.synth import chessboard, render_distorted
from zoomcorr.calib.zoomfit import fit_zoom_law
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.zoomlaw import PAPER_LAW, ErrorBand, Spline, curve_from_dict

EXE = str(Path(sys.executable).parent / "zoomcorr")


def test_the_spline_passes_through_its_samples_and_keeps_their_shape():
    f = np.array([4.0, 6.0, 9.0, 15.0, 30.0, 50.0])
    v = np.array([-3.0, -1.0, -0.2, 0.3, 0.5, 0.45])   # rising, then a turn between the last two
    s = Spline(tuple(f), tuple(v))
    assert np.allclose(s(f), v, atol=1e-12)
    fs = np.linspace(4, 50, 2000)
    ys = s(fs)
    for a, b, va, vb in zip(f, f[1:], v, v[1:]):
        seg = ys[(fs >= a) & (fs <= b)]
        # between two samples the curve stays between their values, monotone (no swing)
        assert seg.min() >= min(va, vb) - 1e-12 and seg.max() <= max(va, vb) + 1e-12
        d = np.diff(seg)
        assert np.all(d >= -1e-12) or np.all(d <= 1e-12)
    assert s(3.0) == pytest.approx(v[0]) and s(80.0) == pytest.approx(v[-1])   # ends held
    assert [s(x) for x in fs[::97]] == pytest.approx(ys[::97], rel=1e-12)     # one focal length as many
    assert curve_from_dict(s.to_dict()) == s


def test_the_spline_reproduces_a_law_linear_in_1_over_f_exactly():
    f = np.array([4.1, 5.6, 13.2, 50.0])
    law = Spline(tuple(f), tuple(-2e-7 + 3e-6 / f))
    for x in (4.5, 7.0, 20.0, 44.0):
        assert law(x) == pytest.approx(-2e-7 + 3e-6 / x, rel=1e-12)
    zoom = Spline((0.0, 0.5, 1.0), (1.0, 2.0, 3.0), "f")
    assert zoom(0.25) == pytest.approx(1.5)


def test_k1_and_k2_together_follow_the_correction_and_keep_every_sample():
    f = np.array([4.0, 6.0, 10.0, 20.0, 40.0])
    k1 = np.array([-9e-7, -5e-7, -2.4e-7, -6e-8, 1e-8])
    k2 = np.array([2e-13, 0.0, 4e-14, 0.0, 0.0])     # k2 kept at some focal lengths only
    c = np.full(5, 359.5)
    law = fit_zoom_law(f, k1, c, c, k2=k2, frame_size=(720, 576))
    assert law.choices["k1"] == law.choices["k2"] == "correction spline(1/f)"
    for x, a, b in zip(f, k1, k2):
        m = law.at(x)
        assert m.k1 == pytest.approx(a, rel=1e-9) and m.k2 == pytest.approx(b, rel=1e-9, abs=1e-24)
    # between two samples the corner's correction stays between theirs
    r = np.hypot(359.5, 287.5)
    corner = lambda m: r / (1 + m.k1 * r * r + m.k2 * r ** 4) - r  # noqa: E731
    for lo, hi in zip(f, f[1:]):
        ends = sorted([corner(law.at(lo)), corner(law.at(hi))])
        for x in np.linspace(lo, hi, 7)[1:-1]:
            assert ends[0] - 1e-9 <= corner(law.at(x)) <= ends[1] + 1e-9
    assert curve_from_dict(law.k2.to_dict()) == law.k2
    with pytest.raises(InputError, match="correction_spline needs"):
        curve_from_dict(dict(law.k1.to_dict(), radii_px=[300.0, 100.0]))


def test_auto_takes_the_spline_inside_the_range_and_a_form_beyond_it():
    f = np.array([4.1, 7.8, 19.2, 43.0])
    ms = [PAPER_LAW.at(x) for x in f]
    args = (f, [m.k1 for m in ms], [m.xc for m in ms], [m.yc for m in ms])
    inside = fit_zoom_law(*args)
    assert inside.choices["k1"] == "spline(1/f)"
    # the paper's law between four of its templates: within 0.1 % of the corner's correction
    for x in (5.0, 12.0, 30.0):
        assert abs(inside.at(x).k1 - PAPER_LAW.at(x).k1) < 1.5e-8
    beyond = fit_zoom_law(*args, focal_range_mm=(3.0, 50.0))
    assert not beyond.choices["k1"].startswith("spline")


def _family_lens(rng, lo=None, ratio=None, n=7):
    """A zoom lens of one family: k1 quadratic in 1/f, barrel at the wide end turning to pincushion."""
    lo = lo or rng.uniform(4, 20)
    f = np.geomspace(lo, lo * (ratio or rng.uniform(8, 12)), n)
    return f, rng.uniform(-9e-7, -5e-7) * ((lo / f) ** 2 - 0.05)


def test_two_samples_take_the_shape_between_them_from_the_prior():
    rng = np.random.default_rng(5)
    size, c2 = (720, 576), np.full(2, 359.5)
    family = zp.Prior.learn([zp.lens_curve(f, k1, 0 * k1, size) for f, k1 in (_family_lens(rng) for _ in range(40))])
    f, k1 = _family_lens(rng, lo=6.0, ratio=10.0)
    ends = [0, len(f) - 1]
    law = fit_zoom_law(f[ends], k1[ends], c2, c2, frame_size=size, prior=family)
    assert law.choices["k1"] == "prior mean(1/f)" and law.choices["k2"] == "zero"
    for i in ends:       # every sample kept
        assert law.at(f[i]).k1 == pytest.approx(k1[i], rel=1e-9) and law.at(f[i]).k2 == 0
    line = fit_zoom_law(f[ends], k1[ends], c2, c2)   # no frame size: a line in 1/f, as without a prior
    assert line.choices["k1"] == "poly1(1/f)"
    err = lambda m, i: zp.law_error(m.k1, m.k2, k1[i], 0.0, size)  # noqa: E731
    inner = range(1, len(f) - 1)
    assert max(err(law.at(f[i]), i) for i in inner) < 0.2 * max(err(line.at(f[i]), i) for i in inner)
    assert curve_from_dict(law.k1.to_dict()) == law.k1
    # with k2 the correction at both radii; beyond the samples' range, or keyed by zoom: the line
    pair = fit_zoom_law(f[ends], k1[ends], c2, c2, k2=[2e-13, 0.0], frame_size=size, prior=family)
    assert pair.choices["k1"] == pair.choices["k2"] == "prior mean(1/f)"
    assert pair.at(f[0]).k2 == pytest.approx(2e-13, rel=1e-9) and pair.at(f[-1]).k1 == pytest.approx(k1[-1], rel=1e-9)
    wide = fit_zoom_law(f[ends], k1[ends], c2, c2, frame_size=size, focal_range_mm=(f[0], 2 * f[-1]), prior=family)
    assert wide.choices["k1"] == "poly1(1/f)"
    zoom = fit_zoom_law([0.0, 1.0], k1[ends], c2, c2, frame_size=size, key="zoom", prior=family)
    assert zoom.choices["k1"] == "poly1(f)"
    # two focal lengths close together (a part of a zoom's range, likely), or no distortion at all: the line
    near = fit_zoom_law(f[[2, 3]], k1[[2, 3]], c2, c2, frame_size=size, prior=family)
    assert f[3] < zp.PRIOR_LAW_MIN_SPAN * f[2] and near.choices["k1"] == "poly1(1/f)"
    assert fit_zoom_law(f[ends], [0.0, 0.0], c2, c2, frame_size=size, prior=family).choices["k1"] == "poly1(1/f)"


@pytest.fixture(scope="module")
def prior():
    return zp.Prior.load()


def test_the_shipped_prior_loads_and_says_where_it_came_from(prior):
    assert prior.lenses >= 200 and "lensfun" in prior.source and "CC BY-SA" in prior.source
    assert prior.mean.shape == (len(zp.RADII) * zp.GRID,) and prior.factor.shape[0] == len(prior.mean)
    assert set(prior.bands) == set(zp.CASES) and all(b[0] > 0 and min(b) >= 0 for b in prior.bands.values())
    assert prior.constants(3) == prior.bands["3"] and prior.constants(1) == prior.bands["2"]
    assert prior.constants(17) == prior.bands["all but one"]
    d = json.loads((Path(zp.__file__).parent.parent / "data" / zp.PRIOR_NAME).read_text())
    cases = d["validation"]["cases"]
    assert all(c["coverage"] >= zp.COVERAGE for c in cases.values())   # as built, by cross-validation


def test_corrections_and_coefficients_are_inverse():
    size = (720, 576)
    d = zp.corrections([-6e-7], [2e-13], size)
    assert d.shape == (1, 2) and d[0, 1] > 0   # barrel: corrected radii grow
    assert np.allclose(zp.coefficients(d[0], size), [-6e-7, 2e-13], rtol=1e-9)
    assert zp.position(zp.variable(0.3, 4.0, 50.0), 4.0, 50.0) == pytest.approx(0.3)


def paper_uncertainty(focals, prior, span=None):
    ms = [PAPER_LAW.at(x) for x in focals]
    c = [m.xc for m in ms]
    law = fit_zoom_law(focals, [m.k1 for m in ms], c, c, focal_range_mm=span)
    return law, zp.Uncertainty(focals, [m.k1 for m in ms], [0.0] * len(ms), None, (720, 576),
                               law.focal_range_mm, law, prior=prior)


def test_the_band_is_narrow_at_the_samples_and_wide_between_them(prior):
    law, unc = paper_uncertainty([4.1, 13.2, 50.0], prior)
    band = unc.band()
    assert np.all(np.diff(band.x) > 0) and np.all(band.px > 0)
    at = {x: band.at(x) for x in (4.1, 6.5, 13.2, 30.0, 50.0)}
    assert at[6.5] > at[4.1] and at[6.5] > at[13.2] and at[30.0] > at[50.0]
    # the paper's own law between three templates is off by less than its band
    for x in (5.0, 6.5, 9.0, 25.0, 40.0):
        m, t = law.at(x), PAPER_LAW.at(x)
        assert zp.law_error(m.k1, m.k2, t.k1, t.k2, (720, 576)) <= band.at(x)


def test_the_departure_term_follows_where_the_samples_bend(prior):
    """The law's distance from the smooth form through its samples: none where the samples lie on a
    line in 1/f (the spline is that line), px where one sample bends off it, the largest near it."""
    f = np.geomspace(4, 40, 5)
    k1 = -1e-7 + 1.2e-6 / f
    c, z = np.full(5, 359.5), np.zeros(5)
    straight = fit_zoom_law(f, k1, c, c, frame_size=(720, 576))
    unc = zp.Uncertainty(f, k1, z, None, (720, 576), straight.focal_range_mm, straight, prior=prior)
    assert unc.departure_px.max() < 1e-6
    k1[2] += 2e-8
    bent = fit_zoom_law(f, k1, c, c, frame_size=(720, 576))
    unc = zp.Uncertainty(f, k1, z, None, (720, 576), bent.focal_range_mm, bent, prior=prior)
    dep = unc.departure_px
    assert dep.max() > 0.1
    assert abs(np.log(unc.grid_x[np.argmax(dep)] / f[2])) < abs(np.log(f[1] / f[2]))
    assert unc.terms(f[2])[2] == pytest.approx(dep.max(), rel=0.3)


def test_the_suggested_focal_length_shrinks_the_worst_band(prior):
    focals = [4.1, 13.2, 50.0]
    _, unc = paper_uncertainty(focals, prior)
    worst = unc.band().worst()[1]
    (x1, w1), (x2, w2) = unc.suggest(2)
    assert w2 <= w1 < worst
    assert all(min(abs(1 / x - 1 / f) for f in focals) > 0.005 for x in (x1, x2))   # not a sample again
    # taking the suggestion does shrink the worst band, as foretold (within the band's floor)
    _, more = paper_uncertainty(sorted(focals + [x1]), prior)
    assert more.band().worst()[1] < worst


def test_cross_validation_and_the_band_calibration_on_a_few_lenses(prior):
    rng = np.random.default_rng(3)
    lenses = []
    for i in range(12):
        f = np.geomspace(10, 10 * rng.uniform(3, 8), 7)
        k1 = -1.2e-6 * (10 / f) ** 1.5 + rng.normal(0, 2e-8, len(f)) + 2e-7
        lenses.append(((f"maker{i}", "zoom"), f, k1, np.zeros(len(f)), None))
    rows = zp.cross_validate(lenses, lambda g: prior, cases=("3", "all but one"))
    assert {r[0] for r in rows} == {"3", "all but one"} and all(np.isfinite(r[1]) for r in rows)
    constants = zp.calibrate_band(rows)
    assert set(constants) == {"3", "all but one"}
    summary = zp.band_summary([(c, e, zp.band_value(constants[c], *terms)) for c, e, *terms in rows])
    assert all(v["coverage"] >= zp.COVERAGE for v in summary.values())
    parts = zp.folds(lenses, 4)
    assert sum(len(p) for p in parts) == 12 and not set.intersection(*parts)


def test_a_calibration_keeps_its_band(tmp_path, prior):
    law, unc = paper_uncertainty([4.1, 13.2, 50.0], prior)
    cal = Calibration((720, 576), law, [], {}, band=unc.band())
    cal.save(tmp_path / "lens.json")
    back = Calibration.load(tmp_path / "lens.json")
    assert back.band_at(6.5) == pytest.approx(cal.band.at(6.5), abs=1e-4)
    assert Calibration((720, 576), law).band_at(6.5) is None
    d = json.loads((tmp_path / "lens.json").read_text())
    d["band"]["px"] = d["band"]["px"][:-1]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="band must be"):
        Calibration.load(tmp_path / "bad.json")
    with pytest.raises(InputError, match="band must be"):
        ErrorBand.from_dict({"x": [1, 2]}, "band")
    zoom = ErrorBand(np.array([0.0, 0.5, 1.0]), np.array([1.0, 2.0, 1.0]), (720, 576), "f")
    assert ErrorBand.from_dict(zoom.to_dict()).at(0.25) == pytest.approx(1.5)   # a zoom position: linear


def test_a_corrupt_prior_is_one_clear_error(tmp_path):
    p = tmp_path / "prior.json"
    p.write_text('{"schema": "zoomcorr-zoom-prior", "radii": [0.5, 1.0], "grid": 41, "mean": [1]}')
    with pytest.raises(InputError, match="is not a zoomcorr zoom prior"):
        zp.Prior.load(p)
    p.write_text("{")
    with pytest.raises(InputError, match="cannot read the zoom prior"):
        zp.Prior.load(p)


def test_cli_calibrate_from_three_templates_prints_the_band_and_the_next_shots(tmp_path):
    board = lambda x, y: chessboard(x, y, square=40, origin=(7, 3), angle_deg=2)  # noqa: E731
    args = []
    for f in (4.1, 13.2, 50.0):
        p = tmp_path / f"t{f}.png"
        cv2.imwrite(str(p), render_distorted(board, PAPER_LAW.at(f), 720, 576, noise=1.0))
        args.append(f"{p}@{f}")
    r = subprocess.run([EXE, "calibrate", *args, "-o", str(tmp_path / "lens.json"), "-q", "--suggest", "2"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    assert out[1].startswith("band (how far the correction may be off, px at 720x576): 4.1 mm ")
    assert out[2].startswith("  worst ") and out[3].startswith("next to shoot: ") and ", then " in out[3]
    cal = Calibration.load(tmp_path / "lens.json")
    assert cal.law.choices["k1"] == "spline(1/f)" and cal.band is not None
    assert band_report(cal) == out[1:3]
    r = subprocess.run([EXE, "calibrate", *args, "-o", str(tmp_path / "x.json"), "--suggest", "two"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "expected a count of 0 or more, got 'two'" in r.stderr


def test_a_prior_without_band_constants_per_case_is_refused(tmp_path, prior):
    d = prior.to_dict()
    del d["bands"]
    d.update(alpha=1.0, beta=0.0, floor=0.0)        # one set for every case, as an older prior had
    (tmp_path / "p.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="not a zoomcorr zoom prior"):
        zp.Prior.load(tmp_path / "p.json")
    d["bands"] = {c: [1.0, 0.0, 0.0, -0.1] for c in zp.CASES}
    (tmp_path / "p.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="4 finite, >= 0"):
        zp.Prior.load(tmp_path / "p.json")
    d["bands"] = {c: [1.0, 0.0, 0.1] for c in zp.CASES}     # three, as a prior had before the departure
    (tmp_path / "p.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="4 finite, >= 0"):
        zp.Prior.load(tmp_path / "p.json")
