"""Zoom laws fitted to samples, the calibration file, calibration from templates, video."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from zoomcorr import InputError
from zoomcorr.calib.calibrate import calibrate_templates
from zoomcorr.calib.synth import chessboard, render_distorted
from zoomcorr.calib.zoomfit import fit_zoom_law
from zoomcorr.host.calibration import SCHEMA_VERSION, Calibration
from zoomcorr.host.zoomlaw import PAPER_LAW, PAPER_TEMPLATE_FOCALS_MM, FocalRangeWarning

EXE = str(Path(sys.executable).parent / "zoomcorr")
F = np.array(PAPER_TEMPLATE_FOCALS_MM)


def paper_samples(focals=F):
    ms = [PAPER_LAW.at(f) for f in focals]
    return focals, [m.k1 for m in ms], [m.xc for m in ms], [m.yc for m in ms]


@pytest.mark.parametrize("kind", ["table", "spline", "paper", "inverse", "rational", "auto"])
def test_fit_reproduces_samples_or_the_law(kind):
    f, k, x, y = paper_samples()
    law = fit_zoom_law(f, k, x, y, kind=kind)
    assert law.focal_range_mm == (4.1, 50.0)
    if kind in ("table", "paper", "auto"):
        for fi, ki, xi in zip(f, k, x):
            assert law.at(fi).k1 == pytest.approx(ki, rel=0.05, abs=3e-9)
            assert law.at(fi).xc == pytest.approx(xi, abs=0.05)
    # between samples every kind stays close to the generating law
    for fm in (5.0, 9.9, 25.0, 40.0):
        assert abs(law.at(fm).k1 - PAPER_LAW.at(fm).k1) < 3e-8


def test_auto_from_many_samples_is_the_spline_halfway_to_the_smooth_form():
    """Past SPLINE_MAX_SAMPLES, inside their range: the spline through points halfway between each
    sample and the form leave-one-out picks, for k1 alone and for k1 with k2 (correction spline)."""
    from zoomcorr.calib.zoomfit import SPLINE_MAX_SAMPLES, joint_loo_forms, loo_form

    f, k, x, y = paper_samples()
    assert len(f) > SPLINE_MAX_SAMPLES
    k = np.array(k) * (1 + 0.2 * np.sin(np.arange(len(f))))   # samples off any smooth form
    form, label = loo_form("k1", f, k, True)
    law = fit_zoom_law(f, k, x, y)
    assert law.choices["k1"] == f"spline(1/f) halfway to {label}"
    for fi, ki in zip(f, k):
        assert law.at(fi).k1 == pytest.approx((ki + float(form(fi))) / 2, rel=1e-9)
    assert law.at(f[3]).k1 != pytest.approx(k[3], rel=1e-3)   # neither the samples ...
    assert law.at(f[3]).k1 != pytest.approx(float(form(f[3])), rel=1e-3)   # ... nor the form

    k2 = -0.02 * np.array(k) ** 2
    law2 = fit_zoom_law(f, k, x, y, k2=k2, frame_size=(720, 576))
    (c1, label2), (c2, _) = joint_loo_forms(f, k, k2, True, np.hypot(720, 576) / 2)
    assert law2.choices["k1"] == law2.choices["k2"] == f"correction spline(1/f) halfway to {label2}"
    for fi, ki, k2i in zip(f, k, k2):   # the correction spline passes through its points' corrections
        m = law2.at(fi)
        assert m.k1 == pytest.approx((ki + float(c1(fi))) / 2, rel=1e-6, abs=1e-14)
        assert m.k2 == pytest.approx((k2i + float(c2(fi))) / 2, rel=1e-6, abs=1e-20)
    # outside the samples' range the smooth form alone (a spline cannot extrapolate)
    assert not fit_zoom_law(f, k, x, y, focal_range_mm=(3.0, 50.0)).choices["k1"].startswith("spline")


def test_table_is_monotone_between_samples():
    f, k, x, y = paper_samples()
    law = fit_zoom_law(f, k, x, y, kind="table")
    fs = np.linspace(4.1, 50, 500)
    ks = np.array([law.at(v).k1 for v in fs])
    for a, b in zip(f[:-1], f[1:]):
        seg = ks[(fs >= a) & (fs <= b)]
        assert np.all(np.diff(seg) >= -1e-20) or np.all(np.diff(seg) <= 1e-20)


def test_auto_picks_a_parametric_form_when_extrapolating():
    f, k, x, y = paper_samples()
    law = fit_zoom_law(f, k, x, y, kind="auto", focal_range_mm=(3.0, 50.0))
    assert law.choices["k1"] != "table"
    assert abs(law.at(3.6).k1 - PAPER_LAW.at(3.6).k1) < 1e-8   # docs/paper-errata.md test vector -3.084e-7


def test_outside_range_is_flagged():
    f, k, x, y = paper_samples()
    law = fit_zoom_law(f, k, x, y, kind="table")
    with pytest.warns(UserWarning, match="outside the calibrated range"):
        law.at(60.0)
    with pytest.raises(InputError):
        law.at(2.0, strict=True)


@pytest.mark.parametrize("args,match", [
    (([], [], [], []), "at least 1"),
    (([4.0, 4.0, 5.0], [0, 0, 0], [1, 1, 1], [1, 1, 1]), "distinct"),
    (([4.0, 5.0, 6.0], [0, 0], [1, 1, 1], [1, 1, 1]), "equal lengths"),
    (([4.0, 5.0, float("nan")], [0, 0, 0], [1, 1, 1], [1, 1, 1]), "finite"),
])
def test_fit_bad_samples(args, match):
    with pytest.raises(InputError, match=match):
        fit_zoom_law(*args)


def test_calibration_file_round_trip(tmp_path):
    f, k, x, y = paper_samples()
    cal = Calibration((720, 576), fit_zoom_law(f, k, x, y), [{"focal_mm": 4.1, "k1": k[0], "xc": x[0], "yc": y[0],
                                                              "confident": True, "source": "t.png"}])
    p = cal.save(tmp_path / "lens.json")
    back = Calibration.load(p)
    assert back.frame_size == (720, 576)
    for fm in (4.1, 10.0, 50.0):
        assert back.at(fm) == cal.at(fm)
    assert json.loads(p.read_text())["schema_version"] == SCHEMA_VERSION


@pytest.mark.parametrize("mutate,match", [
    (lambda d: d.update(schema_version=SCHEMA_VERSION + 1), "newer than this zoomcorr reads"),
    (lambda d: d.pop("law"), "misses 'law'"),
    (lambda d: d.update(frame_size="big"), "frame_size"),
    (lambda d: d["law"]["k1"].update(kind="magic"), "unknown curve kind"),
    (lambda d: d.update(schema="other"), "not a zoomcorr calibration"),
    (lambda d: d["law"].update(focal_range_mm=[5, 1]), "0 < low <= high"),
])
def test_bad_calibration_files(tmp_path, mutate, match):
    d = Calibration.paper_camera().to_dict()
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=match):
        Calibration.load(p)


def test_malformed_json(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Calibration.load(p)


def board(x, y):
    return chessboard(x, y, square=32, origin=(7, 5), angle_deg=2)


def test_calibrate_from_templates_refuses_blank_ones():
    focals = [4.1, 7.8, 19.2, 43.0]
    templates = [(f"t{f}", render_distorted(board, PAPER_LAW.at(f), 720, 576, noise=1.0), f) for f in focals]
    templates.insert(2, ("blank", np.full((576, 720), 128, np.uint8), 13.2))
    cal = calibrate_templates(templates, kind="auto", progress=False)
    used = [s for s in cal.samples if s["confident"]]
    assert len(used) == 4 and not [s for s in cal.samples if s["source"] == "blank"][0]["confident"]
    for s in used:
        assert abs(s["k1"] - PAPER_LAW.at(s["focal_mm"]).k1) < 5e-9
    for f in focals:  # 4 samples: the law is coarser than each of them
        assert abs(cal.at(f).k1 - PAPER_LAW.at(f).k1) < 4e-8
    with pytest.raises(InputError, match="none of the 1 focal lengths gave a confident estimate: 13.2 mm"):
        calibrate_templates(templates[2:3], progress=False)
    # one good focal length is a valid calibration: a constant law
    single = calibrate_templates(templates[1:3], progress=False)
    assert single.law.focal_range_mm == (7.8, 7.8)
    assert abs(single.at(7.8).k1 - PAPER_LAW.at(7.8).k1) < 5e-9


def test_calibrate_several_shots_per_focal_length(capsys):
    """Repeated focal lengths are one sample, fitted jointly; a shot of another zoom position is flagged."""
    focals = [4.1, 4.1, 4.1, 19.2, 19.2]
    boards = [lambda x, y, a=a: chessboard(x, y, square=36, origin=(5 + 7 * a, 3 + 5 * a), angle_deg=2 + a)
              for a in range(3)]
    templates = [(f"s{i}", render_distorted(boards[i % 3], PAPER_LAW.at(f), 720, 576, noise=1.0, seed=i), f)
                 for i, f in enumerate(focals)]
    templates.append(("odd", render_distorted(boards[1], PAPER_LAW.at(9.0), 720, 576, noise=1.0), 4.1))
    cal = calibrate_templates(templates, progress=True)
    assert [s["focal_mm"] for s in cal.samples] == [4.1, 19.2]
    wide = cal.samples[0]
    assert [p["source"] for p in wide["images"]] == ["s0", "s1", "s2", "odd"]
    assert [p["disagrees"] for p in wide["images"]] == [False, False, False, True]
    assert wide["confident"] and wide["centre"] == "fitted" and wide["method"] == "chessboard"
    assert abs(wide["k1"] - PAPER_LAW.at(4.1).k1) < 5e-9
    assert "disagreeing, left out: odd" in capsys.readouterr().err


def test_cli_calibrate(tmp_path):
    args = []
    for f in (4.1, 7.8, 19.2, 43.0):
        p = tmp_path / f"t{f}.png"
        cv2.imwrite(str(p), render_distorted(board, PAPER_LAW.at(f), 720, 576, noise=1.0))
        args.append(f"{p}@{f}")
    r = subprocess.run([EXE, "calibrate", *args, "-o", str(tmp_path / "lens.json"), "-q"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    cal = Calibration.load(tmp_path / "lens.json")
    assert cal.frame_size == (720, 576) and len(cal.samples) == 4
    assert (tmp_path / "lens.png").stat().st_size > 1000
    r = subprocess.run([EXE, "calibrate", "nofocal.png", "-o", str(tmp_path / "x.json")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "PATH@FOCAL_MM" in r.stderr


def test_one_and_two_samples(tmp_path):
    """One focal length: a constant law (a fixed lens) that survives its file; two: k1 linear in 1/f."""
    one = fit_zoom_law([8.0], [-1e-6], [320.0], [240.0], k2=[2e-13])
    m = one.at(8.0)
    assert (m.k1, m.k2, m.xc, m.yc) == (-1e-6, 2e-13, 320.0, 240.0)
    assert one.focal_range_mm == (8.0, 8.0)
    with pytest.warns(FocalRangeWarning):
        assert one.at(20.0).k1 == -1e-6
    with pytest.raises(InputError, match="outside the calibrated range"):
        one.at(20.0, strict=True)
    cal = Calibration((640, 480), one, [], {})
    cal.save(tmp_path / "fixed.json")
    assert Calibration.load(tmp_path / "fixed.json").at(8.0) == m
    two = fit_zoom_law([4.0, 8.0], [-2e-6, -1e-6], [318.0, 322.0], [240.0, 240.0])
    assert two.at(4.0).k1 == pytest.approx(-2e-6) and two.at(8.0).k1 == pytest.approx(-1e-6)
    assert two.at(16.0 / 3).k1 == pytest.approx(-1.5e-6)   # halfway in 1/f
    assert two.at(6.0).xc == pytest.approx(320.0)


def test_calibrate_from_a_zoom_sweep(tmp_path):
    """calibrate --video --focal-log: the sharpest frame in each band of the focal range are the candidates;
    the ends of the sweep are calibrated, then the candidates where the law is least sure."""
    from zoomcorr.perf.clips import write_video

    focals = np.geomspace(4.1, 43.0, 10)
    frames = [render_distorted(board, PAPER_LAW.at(f), 720, 576, noise=1.0, seed=i) for i, f in enumerate(focals)]
    frames = [np.repeat(f[:, :, None], 3, axis=2) for f in frames]
    frames.insert(3, cv2.GaussianBlur(frames[3], (0, 0), 4))   # a blurred frame in band 2 (focal of frame 2)
    logged = list(focals[:3]) + [focals[2]] + list(focals[3:])
    write_video(tmp_path / "sweep.mp4", frames, fps=5, crf=12)
    (tmp_path / "log.csv").write_text("frame,focal_mm\n" + "".join(f"{i},{f}\n" for i, f in enumerate(logged)))
    r = subprocess.run([EXE, "calibrate", "--video", str(tmp_path / "sweep.mp4"), "--focal-log",
                        str(tmp_path / "log.csv"), "--frames", "5", "-o", str(tmp_path / "lens.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "5 frames picked" in r.stderr
    cal = Calibration.load(tmp_path / "lens.json")
    assert len(cal.samples) == 5 and all(s["confident"] for s in cal.samples)
    assert "frame 3" not in [s["source"] for s in cal.samples]        # the blurred one lost to frame 2
    assert cal.law.focal_range_mm == (focals[0], focals[-1])            # both ends of the sweep taken
    assert cal.band is not None
    for s in cal.samples:
        assert abs(s["k1"] - PAPER_LAW.at(s["focal_mm"]).k1) < 2e-8
    assert cal.provenance["video"].endswith("sweep.mp4")
    bad = subprocess.run([EXE, "calibrate", "--video", str(tmp_path / "sweep.mp4"), "-o", str(tmp_path / "x.json")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--video and --focal-log go together" in bad.stderr
