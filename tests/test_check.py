"""zoomcorr check: a calibration against a rendered flight, the right one, a wrong one, an open field."""

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from zoomcorr.calib.check import check_frames, refined, table
from zoomcorr.calib.metrics import model_difference
from zoomcorr.calib.zoomfit import fit_zoom_law
from zoomcorr.host import klv
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.zoomkey import from_law
from zoomcorr.perf.clips import write_video
from zoomcorr.perf.flight import line_scene, render_flight, sweep

EXE = shutil.which("zoomcorr", path=str(Path(sys.executable).parent))
W, H, N = 360, 288, 96
SENSOR_MM = 5.6                            # the width of a 1/2.5" sensor, for the flight's KLV


def hfov_of(f_mm):
    return math.degrees(2 * math.atan(SENSOR_MM / (2 * f_mm)))


def run(*args, cwd=None):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=600, check=False, cwd=cwd)


def scaled_law(cal, factor):
    """Another copy of the lens: k1 off by ``factor`` at every focal length (samples and law)."""
    fs = np.array([4.1, 5.6, 7.8, 13.2, 19.2, 29.0, 35.9, 43.0, 50.0])
    ms = [cal.at(f) for f in fs]
    law = fit_zoom_law(fs, [factor * m.k1 for m in ms], [m.xc for m in ms], [m.yc for m in ms],
                       frame_size=cal.frame_size)
    samples = [{"focal_mm": float(f), "k1": factor * m.k1, "k2": 0.0, "xc": m.xc, "yc": m.yc, "confident": True,
                "centre_std_px": None} for f, m in zip(fs, ms)]
    return Calibration(cal.frame_size, law, samples)


def moved_centre(cal, dx, dy):
    """The lens with its distortion centre moved by (dx, dy) px of its frame at every focal length."""
    fs = np.array([4.1, 5.6, 7.8, 13.2, 19.2, 29.0, 35.9, 43.0, 50.0])
    ms = [cal.at(f) for f in fs]
    law = fit_zoom_law(fs, [m.k1 for m in ms], [m.xc + dx for m in ms], [m.yc + dy for m in ms],
                       frame_size=cal.frame_size)
    samples = [{"focal_mm": float(f), "k1": m.k1, "k2": 0.0, "xc": m.xc + dx, "yc": m.yc + dy, "confident": True,
                "centre_std_px": None} for f, m in zip(fs, ms)]
    return Calibration(cal.frame_size, law, samples)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A flight over a scene of straight segments (perf/check_bench.py also flies over the real photos)."""
    d = tmp_path_factory.mktemp("flight")
    true = Calibration.paper_camera()
    view = true.frames((W, H))
    focals = sweep(4.1, 50, N)
    models = [view(true.at(f)) for f in focals]
    scene = line_scene()
    frames = render_flight(scene, models, focals, (W, H))
    write_video(d / "flight.mp4", frames, fps=24)
    # the same flight with its field of view in MISB ST 0601 KLV, one packet a frame
    write_video(d / "flight.ts", frames, fps=24, klv=[(i / 24, klv.encode({
        2: (1_700_000_000_000_000 + round(i / 24 * 1e6)).to_bytes(8, "big"), 16: klv.fov_bytes(hfov_of(f)),
        17: klv.fov_bytes(0.8 * hfov_of(f))})) for i, f in enumerate(focals)])
    write_video(d / "second.mp4", render_flight(scene, models, focals, (W, H), seed=3), fps=24)
    (d / "flight.csv").write_text("frame,focal_mm\n" + "".join(f"{i},{float(f)!r}\n" for i, f in enumerate(focals)))
    true.save(d / "right.json")
    scaled_law(true, 1.3).save(d / "wrong.json")
    # an open field: texture, no straight lines
    rng = np.random.default_rng(5)
    field = (rng.random((90, 134)) * 255).astype(np.uint8)
    import cv2
    field = cv2.resize(cv2.GaussianBlur(field, (0, 0), 1.5), (1072, 712), interpolation=cv2.INTER_CUBIC)
    field = np.dstack([field] * 3)
    write_video(d / "field.mp4", render_flight(field, [view(true.at(f)) for f in focals[:30]], focals[:30], (W, H)),
                fps=24)
    return d


def test_the_right_calibration_is_ok_and_a_wrong_one_drifts(flight, tmp_path):
    r = run("check", flight / "flight.mp4", "--calib", flight / "right.json", "--focal-log", flight / "flight.csv",
            "--bands", "4", "--json", "-q", "--plot", tmp_path / "right.png")
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert report["verdict"] == "ok"
    confident = [b for b in report["bands"] if b["confident"]]
    assert len(confident) >= 2 and all(b["verdict"] == "ok" for b in confident), report
    assert set(report["bands"][0]) >= {"focal_mm", "frames", "lines", "residual_px", "confident", "verdict"}
    assert report["bands"][0]["focal_mm"][0] == pytest.approx(4.1)
    assert (tmp_path / "right.png").stat().st_size > 1000
    assert "verdict OK" in r.stdout
    assert not report["centre"]["moved"] and "centre held" in r.stdout, report["centre"]

    r = run("check", flight / "flight.mp4", "--calib", flight / "wrong.json", "--focal-log", flight / "flight.csv",
            "--bands", "4", "--json", "-q", "--plot", tmp_path / "wrong.png", "--refine", "-o", tmp_path / "new.json")
    assert r.returncode == 4, r.stdout + r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    wide = report["bands"][0]
    assert report["verdict"] == "drift" and wide["verdict"] == "drift" and wide["residual_px"] > 1.0, report
    # the refined law is nearer the truth where the flight saw lines (README: how near, on the benchmark)
    true, wrong, new = (Calibration.load(p) for p in (flight / "right.json", flight / "wrong.json",
                                                       tmp_path / "new.json"))
    view = true.frames((W, H))
    for f in (5.0, 6.0, 7.5, 9.0):
        before = model_difference(view(wrong.at(f)), view(true.at(f)), W, H)
        after = model_difference(view(new.at(f)), view(true.at(f)), W, H)
        assert after < 0.25 * before, (f, before, after)
    assert new.provenance["refined_from_flights"] == ["flight.mp4"] and new.provenance["refined_with_bands"]
    # measured by the views, whose terms were added to the samples (the lines' factors are the fallback)
    assert wide["measured_by"] == "views" and wide["view_pairs"] >= 8, wide
    assert len(new.provenance["flight_additions"]["at"]) >= 3 and "flight_factors" not in new.provenance
    assert new.provenance["refine_rounds"] in (1, 2)
    assert any(s.get("source") == "calibration corrected by the flight" for s in new.samples)


def test_a_moved_centre_is_found_by_the_views_of_every_band_and_refined():
    """A centre moved by 3 % and 2.5 % of the frame: most of what it changes a homography absorbs, which
    neither one band's lines nor its views tell apart; every band's views together find the move, the
    check says drift and --refine moves the law's centre back. (At 360x288 the same flight leaves the
    move undetermined, +- 8 px, so this one flies at 720x576, as the benchmark does.)"""
    size = (720, 576)
    true = Calibration.paper_camera()
    view = true.frames(size)
    focals = sweep(4.1, 50, N)
    items = [(im, float(f), i) for i, (im, f) in
             enumerate(zip(render_flight(line_scene(), [view(true.at(f)) for f in focals], focals, size), focals))]
    moved = moved_centre(true, 0.03 * true.frame_size[0], -0.025 * true.frame_size[1])
    check = check_frames(items, moved, size, bands=4)
    shift = view(true.at(5.0)).centre - view(moved.at(5.0)).centre
    centre = check.to_dict()["centre"]
    assert centre["moved"] and math.dist(centre["px"], shift) < 0.3 * math.hypot(*shift), (centre, shift)
    assert any(line.startswith("  centre moved by") for line in table(check))
    wide = check.bands[0]
    assert wide.verdict == "drift" and wide.measured_by == "views", wide.to_dict()
    held = check_frames(items, moved, size, bands=4, centre="fixed")
    assert held.to_dict()["centre"] is None or not held.to_dict()["centre"]["moved"]
    assert held.bands[0].residual_px < 0.5 * wide.residual_px       # what one band's views alone see of it
    new = refined(moved, check, size, recheck=lambda c: check_frames(items, c, size, bands=4))
    for f in (4.5, 6.0, 7.5, 9.0):
        before = model_difference(view(moved.at(f)), view(true.at(f)), *size)
        after = model_difference(view(new.at(f)), view(true.at(f)), *size)
        assert after < 0.35 * before, (f, before, after)
    assert math.dist(view(new.at(6.0)).centre, view(true.at(6.0)).centre) < 0.3 * math.hypot(*shift)
    assert len(new.provenance["flight_additions"]["xc"]) == len(new.provenance["flight_additions"]["at"])


def test_an_open_field_says_not_enough_lines(flight, tmp_path):
    (tmp_path / "field.csv").write_text("frame,focal_mm\n0,4.1\n29,8\n")
    r = run("check", flight / "field.mp4", "--calib", flight / "right.json", "--focal-log", tmp_path / "field.csv",
            "--bands", "2", "--json", "-q", cwd=tmp_path)
    assert r.returncode == 5, r.stdout + r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert report["verdict"] == "unknown"
    assert all(b["verdict"] == "not enough lines" and not b["confident"] for b in report["bands"]), report
    assert (tmp_path / "zoomcorr-check.png").exists()


def test_several_flights_pool_and_bad_arguments(flight, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("flight", "second"):
        shutil.copy(flight / "flight.csv", logs / f"{name}.csv")
    r = run("check", flight / "flight.mp4", flight / "second.mp4", "--calib", flight / "right.json", "--focal-logs",
            logs, "--bands", "3", "--json", "-q", "--plot", tmp_path / "p.png")
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert [v["name"] for v in report["videos"]] == ["flight.mp4", "second.mp4"]
    assert report["frames_sampled"] == sum(v["frames_sampled"] for v in report["videos"])
    assert report["bands"][0]["lines"] == sum(v["bands"][0]["lines"] for v in report["videos"])
    for args, message in ((["--focal-log", flight / "flight.csv", "--focal-logs", logs], "at most one of"),
                          (["--focal-log", flight / "flight.csv", "--refine"], "give -o NEW.json"),
                          (["--focal", "5", "--focal-source", "klv"], "at most one of"),
                          (["--every", "0", "--focal", "5"], "--every must be at least 1")):
        r = run("check", flight / "flight.mp4", "--calib", flight / "right.json", *args, "-q", cwd=tmp_path)
        assert r.returncode == 2 and message in r.stderr, (args, r.stderr)
    r = run("check", flight / "flight.mp4", flight / "second.mp4", "--calib", flight / "right.json", "--focal-log",
            flight / "flight.csv", "-q", cwd=tmp_path)
    assert r.returncode == 2 and "--focal-log is one video" in r.stderr, r.stderr


def test_check_frames_in_the_api():
    """The API on frames in memory: a straight-line scene, the right calibration within 0.2 px, a wrong one
    measured within 25 % of the truth."""
    scene = line_scene(seed=1)
    true = Calibration.paper_camera()
    view = true.frames((W, H))
    focals = sweep(4.1, 14.0, 36)
    frames = render_flight(scene, [view(true.at(f)) for f in focals], focals, (W, H))
    items = [(im, float(f), i) for i, (im, f) in enumerate(zip(frames, focals))]
    right = check_frames(items, true, (W, H), bands=2)
    assert [b.verdict for b in right.bands] == ["ok", "ok"], "\n".join(table(right))
    assert max(b.residual_px for b in right.bands) < 0.2
    # nothing drifted: refining keeps the calibration (factors 1), it does not chase the noise; the
    # built-in law has no samples, so it is refined through its own values
    same = refined(true, right, (W, H))
    assert same.provenance["flight_factors"]["k1"] == [1.0, 1.0] and same.provenance["refine_rounds"] == 1
    assert len(same.samples) == 9 and all(s["taken_from"] == "the calibration's law" for s in same.samples)
    for f in (4.5, 8.0, 13.0, 40.0):
        assert model_difference(view(same.at(f)), view(true.at(f)), W, H) < 0.05
    wrong = check_frames(items, dataclasses.replace(true, law=scaled_law(true, 0.7).law), (W, H), bands=2)
    for b in wrong.bands:
        truth = model_difference(view(scaled_law(true, 0.7).at(b.x_median)), view(true.at(b.x_median)), W, H)
        assert b.verdict == "drift" and abs(b.residual_px - truth) < 0.25 * truth, (b, truth)
    # a calibration of the wide end only, refined from the flight: the law reaches its confident bands
    short = Calibration(true.frame_size, fit_zoom_law(
        [4.1, 5.0, 6.0], [true.at(f).k1 for f in (4.1, 5.0, 6.0)], [true.at(f).xc for f in (4.1, 5.0, 6.0)],
        [true.at(f).yc for f in (4.1, 5.0, 6.0)], frame_size=true.frame_size),
        [{"focal_mm": f, "k1": true.at(f).k1, "k2": 0.0, "xc": true.at(f).xc, "yc": true.at(f).yc,
          "confident": True, "centre_std_px": None} for f in (4.1, 5.0, 6.0)])
    beyond = check_frames(items, short, (W, H), bands=2)
    assert any("beyond the calibrated range 4.1-6 mm" in w for w in beyond.warnings), beyond.warnings
    new = refined(short, beyond, (W, H))
    top = max(b.x_range[1] for b in beyond.bands if b.confident)
    assert top > 6.0 and new.law.focal_range_mm[1] == pytest.approx(top), (table(beyond), new.law.focal_range_mm)



def test_a_law_from_the_flight_alone(flight, tmp_path):
    """``calibrate --scene``: no template, no calibration; the law from the flight's lines where its bands
    saw enough of them, the others named; an open field is refused in one line and writes nothing."""
    out = tmp_path / "scene.json"
    # the paper camera's centre moves by 4-5 % of the frame along the zoom: freed, the fit follows part of it
    r = run("calibrate", "--video", flight / "flight.mp4", "--focal-log", flight / "flight.csv", "--scene",
            "--center", "fit", "-o", out, "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "bands seen" in r.stdout and "bands of the flight" in r.stdout, r.stdout
    true, cal = Calibration.load(flight / "right.json"), Calibration.load(out)
    view = true.frames((W, H))
    lo, hi = cal.law.focal_range_mm
    assert lo < 9.0 and hi == pytest.approx(50.0), (lo, hi)
    for f in np.geomspace(lo, hi, 9):
        assert model_difference(cal.at(f), view(true.at(f)), W, H) < 1.2, f
    prov = cal.provenance
    assert prov["calibrated_from_flight"] == "flight.mp4" and prov["method"] == "scene lines of a flight"
    assert len(prov["bands_seen"]) + len(prov["not_seen"]) == 8
    assert all(s["method"] in ("flight lines", "flight views") for s in cal.samples)
    for line in prov["not_seen"]:
        assert f"not seen (too few lines; the law holds its nearest end there): {line}" in r.stdout

    # the zoom from the flight's own KLV: a law keyed by the field of view, the same lens
    r = run("calibrate", "--video", flight / "flight.ts", "--focal-source", "klv", "--scene", "--center", "fit",
            "-o", tmp_path / "klv.json", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    by_fov = Calibration.load(tmp_path / "klv.json")
    assert by_fov.zoom_key == "hfov_deg"
    narrow, wide = sorted(from_law("hfov_deg", x) for x in by_fov.law.focal_range_mm)     # degrees
    assert wide > 3 * narrow, (narrow, wide)
    for fov in np.geomspace(narrow, wide, 5):
        f = SENSOR_MM / (2 * math.tan(math.radians(fov) / 2))
        assert model_difference(by_fov.at(fov), view(true.at(f)), W, H) < 1.2, (fov, f)

    (tmp_path / "field.csv").write_text("frame,focal_mm\n0,4.1\n29,8\n")
    r = run("calibrate", "--video", flight / "field.mp4", "--focal-log", tmp_path / "field.csv", "--scene", "--bands",
            "2", "-o", tmp_path / "field.json", "-q", cwd=tmp_path)
    assert r.returncode == 2 and "no band of zoom saw enough straight lines" in r.stderr, r.stdout + r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "field.json").exists()
    for args, message in ((["--scene"], "--scene calibrates from a flight"),
                          (["--video", flight / "flight.mp4", "--focal-log", flight / "flight.csv", "--bands", "3"],
                           "--bands, --max-frames and --focal-source are for --scene"),
                          (["--video", flight / "flight.mp4", "--focal-log", flight / "flight.csv", "--scene",
                            "--max-frames", "0"], "--max-frames must be at least 1, got 0")):
        r = run("calibrate", *args, "-o", tmp_path / "x.json", "-q", cwd=tmp_path)
        assert r.returncode == 2 and message in r.stderr, (args, r.stderr)


def test_a_law_from_frames_whose_distortion_changes_sign():
    """The API on frames in memory: barrel at the wide end, pincushion at the long end (k1 crosses zero,
    where no factor on a law could move it), the centre at the frame's; the law within 0.5 px."""
    from zoomcorr.calib.scene import calibrate_frames

    fs = np.array([4.0, 6.0, 9.0, 14.0, 20.0])
    k1 = np.array([-9e-7, -3e-7, 1e-7, 3e-7, 3.5e-7])
    true = Calibration((W, H), fit_zoom_law(fs, k1, [(W - 1) / 2] * 5, [(H - 1) / 2] * 5, frame_size=(W, H)))
    focals = sweep(4.0, 20.0, 80)
    frames = render_flight(line_scene(seed=2), [true.at(f) for f in focals], focals, (W, H))
    scene = calibrate_frames([(im, float(f), i) for i, (im, f) in enumerate(zip(frames, focals))], (W, H), bands=6)
    cal = scene.calibration
    lo, hi = cal.law.focal_range_mm
    assert lo == pytest.approx(4.0) and hi == pytest.approx(20.0), "\n".join(scene.table())
    errors = [model_difference(cal.at(f), true.at(f), W, H) for f in np.geomspace(lo, hi, 13)]
    assert max(errors) < 0.5, (errors, "\n".join(scene.table()))


def test_an_archive_checked_on_ray_is_the_check_in_one_process(flight, tmp_path, ray_alone):
    """``--workers 2``: the flights on a local Ray, one per task; a broken video fails alone (exit 3)."""
    pytest.importorskip("ray", reason="Ray is the optional extra zoomcorr[cluster] (pip install ray)")
    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("flight", "second", "broken"):
        shutil.copy(flight / "flight.csv", logs / f"{name}.csv")
    (tmp_path / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(200))
    shutil.copy(flight / "flight.mp4", tmp_path / "flight.mp4")
    common = ["--calib", flight / "wrong.json", "--focal-logs", "logs", "--bands", "3", "--json", "-q"]
    one = run("check", "flight.mp4", flight / "second.mp4", *common, "--plot", "a.png", cwd=tmp_path)
    assert one.returncode == 4, one.stdout + one.stderr
    # paths relative to this folder, which Ray's workers do not run in
    par = run("check", "flight.mp4", "broken.mp4", flight / "second.mp4", *common, "--workers", "2",
              "--plot", "b.png", cwd=tmp_path)
    assert par.returncode == 3, par.stdout + par.stderr
    assert "broken.mp4: not checked:" in par.stderr, par.stderr
    a, b = (json.loads(r.stdout.strip().splitlines()[-1]) for r in (one, par))
    assert list(b["failed"]) == ["broken.mp4"]
    assert a["bands"] == b["bands"]                      # the same frames, lines and fits
    assert [v["bands"] for v in a["videos"]] == [v["bands"] for v in b["videos"]]
    assert [v["name"] for v in b["videos"]] == ["flight.mp4", "second.mp4"]
    assert b["verdict"] == "drift"


def test_a_moved_centre_is_mostly_a_homography():
    """What lines can see of a drift: the correction difference up to a homography. A moved centre is
    mostly projective (first order), a changed k1 is not."""
    from zoomcorr.calib.metrics import projective_difference
    from zoomcorr.host.model import DivisionModel

    m = DivisionModel(-4e-7, 359.5, 287.5)
    assert projective_difference(m, m, 720, 576) < 1e-9
    moved = DivisionModel(-4e-7, 359.5 + 14, 287.5 - 6)
    full, seen = model_difference(moved, m, 720, 576), projective_difference(moved, m, 720, 576)
    assert full > 1.0 and 0.05 * full < seen < 0.6 * full, (full, seen)
    k1 = DivisionModel(-3e-7, 359.5, 287.5)
    assert projective_difference(k1, m, 720, 576) > 0.7 * model_difference(k1, m, 720, 576)


def test_bent_scene_lines_a_band_left_out_by_lines_and_seen_through_by_views():
    """A band whose lines say another lens than both its neighbours' (as a scene with curves there would):
    measured by lines alone it is named and not used; its views, which do not ask for straight lines,
    measure it as its neighbours."""
    from zoomcorr.calib.check import check_lines
    from zoomcorr.host.model import DivisionModel

    scene = line_scene(seed=2)
    true = Calibration.paper_camera()
    view = true.frames((W, H))
    focals = sweep(4.1, 14.0, 60)
    frames = render_flight(scene, [view(true.at(f)) for f in focals], focals, (W, H))
    wrong = scaled_law(true, 0.8)
    found = check_frames([(im, float(f), i) for i, (im, f) in enumerate(zip(frames, focals))], wrong, (W, H),
                         bands=3).lines_found
    # the middle band's lines bent the other way
    odd = DivisionModel(1.2e-6, (W - 1) / 2, (H - 1) / 2)
    middle = check_lines(found, wrong, (W, H), bands=3).bands[1]
    ids = {id(f) for f in middle.used}
    bent = [dataclasses.replace(f, points=odd.undistort_points(f.points), shown=None, features=None, matches=[])
            if id(f) in ids else dataclasses.replace(f, features=None, matches=[]) for f in found]
    check = check_lines(bent, wrong, (W, H), bands=3)
    assert all(b.confident and b.measured_by == "lines" for b in check.bands), "\n".join(table(check))
    new = refined(wrong, check, (W, H))
    assert len(new.provenance["bands_left_out"]) == 1, new.provenance
    assert "differs from its neighbours'" in new.provenance["bands_left_out"][0]
    assert len(new.provenance["refined_with_bands"]) == 2
    for f in (4.5, 12.0):                      # the law from the other two bands: near the lens again
        assert model_difference(view(new.at(f)), view(true.at(f)), W, H) < \
            0.5 * model_difference(view(wrong.at(f)), view(true.at(f)), W, H)

    # the same bend with the frames' views: the lines say one thing, the views what the lens does
    for f in found:
        if id(f) in ids:
            f.points, f.shown = odd.undistort_points(f.points), None
    check = check_lines(found, wrong, (W, H), bands=3)
    b = check.bands[1]
    truth = model_difference(view(wrong.at(b.x_median)), view(true.at(b.x_median)), W, H)
    assert b.measured_by == "views" and abs(b.residual_px - truth) < 0.15 * truth, (b.to_dict(), truth)
    assert abs(b.lines_px[0] - truth) > 0.5 * truth, (b.lines_px, truth)
    new = refined(wrong, check, (W, H))
    assert new.provenance["bands_left_out"] == [] and len(new.provenance["refined_with_bands"]) == 3
    for f in (4.5, 8.0, 12.0):
        assert model_difference(view(new.at(f)), view(true.at(f)), W, H) < \
            0.25 * model_difference(view(wrong.at(f)), view(true.at(f)), W, H)


def test_the_views_derivatives_are_their_differences():
    """The views' fit differentiates the transfer residuals in closed form (in the four terms, the
    centre's move and the homography's entries): the same as central differences."""
    from zoomcorr.calib.views import _Pair
    from zoomcorr.host.model import DivisionModel

    rng = np.random.default_rng(3)
    pa = rng.uniform([0, 0], [W - 1, H - 1], (40, 2))
    hom = np.array([[1.1, 0.02, -12.0], [-0.01, 1.08, 7.0], [1e-5, -2e-5, 1.0]])
    pb = pa @ hom[:2, :2].T + hom[:2, 2] + rng.normal(0, 0.5, pa.shape)
    ma, mb = DivisionModel(-2e-6, 181.0, 142.0, 3e-12), DivisionModel(-1.5e-6, 178.0, 145.0)
    radius = math.hypot(W / 2, H / 2)
    pair = _Pair(pa, pb, (ma, -0.3), (mb, 0.4), 0, 1, hom.copy())
    t = np.array([0.3, -0.2, 0.5, 0.1, 1.5, -2.0])
    _, jt, jh = pair.linearised(t, radius)
    assert jt.shape == (2 * len(pa), 6)
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1e-4
        num = (pair.linearised(t + e, radius)[0] - pair.linearised(t - e, radius)[0]) / 2e-4
        assert np.allclose(jt[:, k], num, rtol=1e-4, atol=1e-7), k
    for k in range(8):
        step = 1e-6 * max(abs(hom.flat[k]), 1e-3)
        plus, minus = hom.copy(), hom.copy()
        plus.flat[k] += step
        minus.flat[k] -= step
        num = (_Pair(pa, pb, pair.a, pair.b, 0, 1, plus).linearised(t, radius)[0]
               - _Pair(pa, pb, pair.a, pair.b, 0, 1, minus).linearised(t, radius)[0]) / (2 * step)
        assert np.allclose(jh[:, k], num, rtol=1e-4, atol=1e-6 * np.abs(num).max()), k
