"""The edge-voting search: kernels/vote.cl against its NumPy twin, edges, the estimate end to end."""

import json
import math

import numpy as np
import pytest

from zoomcorr import DivisionModel
from zoomcorr.calib.edges import detect_edges
from zoomcorr.calib.estimate import estimate
from zoomcorr.calib.metrics import checkpoint_rmse
from zoomcorr.calib.hough import fast_atan2
from zoomcorr.calib.search import SearchConfig, search, subsample
from zoomcorr.calib.vote_engine import NumpyVoteEngine, OpenCLVoteEngine
from zoomcorr.calib.synth import chessboard, distort_image, render_distorted


def board(x, y):
    return chessboard(x, y, square=40, origin=(5, 7), angle_deg=3)


def test_fast_atan2():
    t = np.linspace(-math.pi + 1e-6, math.pi - 1e-6, 20001)
    for r in (1e-3, 1.0, 1e3):
        err = np.abs(fast_atan2(r * np.sin(t), r * np.cos(t)) - t)
        assert err.max() < 2e-5


@pytest.mark.parametrize("k1", [-2e-6, 1.5e-6])
def test_normals_transform_to_the_straight_line(k1):
    """Points of an undistorted straight line, distorted: their curve's normals map back to the line's."""
    m = DivisionModel(k1, 321.0, 238.0)
    ang = math.radians(20)
    s = np.linspace(-200, 200, 801)
    line = np.column_stack([330 + s * math.cos(ang), 100 + s * math.sin(ang)])
    d = m.distort_points(line)
    tang = np.gradient(d, axis=0)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    back = m.undistort_normals(d[1:-1], nrm[1:-1])
    want = np.array([-math.sin(ang), math.cos(ang)])
    cos = np.abs(back @ want)
    assert np.degrees(np.arccos(np.clip(cos.min(), -1, 1))) < 0.05


def test_subpixel_edges():
    h, w = 60, 100
    x = np.arange(w)[None, :].repeat(h, 0).astype(float)
    edge = 50.3
    img = np.clip((x - edge + 0.5), 0, 1) * 150 + 50  # a step at 50.3, one pixel ramp
    e = detect_edges(img.astype(np.uint8))
    mid = np.abs(e.points[:, 1] - 30) < 20
    assert abs(np.median(e.points[mid, 0]) - edge) < 0.1
    assert np.all(np.abs(np.abs(e.normals[mid, 0]) - 1) < 1e-3)


@pytest.fixture(scope="module")
def small_case():
    true = DivisionModel(-6e-6, 102.0, 73.0)
    img = render_distorted(lambda x, y: chessboard(x, y, square=18, origin=(3, 2), angle_deg=4), true, 200, 150,
                           noise=1.0)
    return true, subsample(detect_edges(img), 1200)


@pytest.fixture(params=["cpu", "other"], ids=["serial-histogram", "atomic-histogram"])
def histogram_mode(request, monkeypatch):
    """Votes counted by one work-item (CPU devices) and with atomics (the GPU build), both on PoCL."""
    import zoomcorr.calib.vote_engine as engine_mod

    monkeypatch.setattr(engine_mod, "device_kind", lambda device: request.param)
    return request.param


@pytest.mark.parametrize("short", [0, 5], ids=["whole-runs", "padded-run"])
def test_vote_kernel_matches_twin(small_case, histogram_mode, short):
    # the kernel takes its points in runs of OpenCLVoteEngine.POINT_RUN; a count that is not a multiple is padded
    true, edges = small_case
    edges = edges.subset(np.arange(len(edges) - short))
    assert (len(edges) % OpenCLVoteEngine.POINT_RUN == 0) == (short == 0)
    cfg = SearchConfig(top_n=16)
    cands = np.array([(k, x, y) for k in np.linspace(-1.2e-5, 4e-6, 9) for x in (96.0, 102.0) for y in (70.0, 73.0)]
                     + [(true.k1, true.xc, true.yc)])
    v_cl, l_cl = OpenCLVoteEngine(edges, cfg).votes(cands, with_lines=True)
    v_np, l_np = NumpyVoteEngine(edges, cfg).votes(cands, with_lines=True)
    assert int(np.argmax(v_cl)) == int(np.argmax(v_np))
    np.testing.assert_allclose(v_cl, v_np, rtol=0.02, atol=1.0)
    assert [len(a) for a in l_cl] == [len(a) for a in l_np]


def test_search_kernel_and_twin_choose_the_same(small_case):
    true, edges = small_case
    cfg = SearchConfig(n1=6, n2=2, n3=2, k1_tolerance=2e-7, top_n=16)
    r_cl = search(OpenCLVoteEngine(edges, cfg))
    r_np = search(NumpyVoteEngine(edges, cfg))
    assert r_cl.levels == r_np.levels and r_cl.candidates == r_np.candidates
    np.testing.assert_allclose([h["best"] for h in r_cl.history], [h["best"] for h in r_np.history])


@pytest.mark.parametrize("true", [DivisionModel(-1e-6, 341.5, 226.0), DivisionModel(2.5e-6, 305.0, 250.0),
                                  DivisionModel(-3.5e-6, 319.5, 239.5)])
@pytest.mark.parametrize("pattern", ["auto", "none"], ids=["chessboard-corners", "edges"])
def test_estimate_recovers_synthetic_parameters(true, pattern):
    img = render_distorted(board, true, 640, 480, noise=1.0)
    est = estimate(img, pattern=pattern)
    assert est.method == ("chessboard" if pattern == "auto" else "edges")
    assert est.confident, est.reasons
    assert est.centre_mode == "fitted"
    # the corners path extrapolates to the frame's corners where the board is not found to the edge
    assert checkpoint_rmse(true, est.model, 640, 480) < (0.3 if pattern == "auto" else 0.25)


def test_fixed_centre():
    true = DivisionModel(-1.5e-6, 319.5, 239.5)
    est = estimate(render_distorted(board, true, 640, 480, noise=1.0), centre="fixed")
    assert (est.xc, est.yc) == (319.5, 239.5)
    assert checkpoint_rmse(true, est.model, 640, 480) < 0.25


def test_no_straight_lines_is_not_confident():
    rng = np.random.default_rng(3)
    blobs = rng.random((24, 32)).astype(np.float32)
    import cv2
    img = cv2.resize(blobs, (640, 480), interpolation=cv2.INTER_CUBIC)
    img = cv2.GaussianBlur(img, (0, 0), 6)
    img = ((img - img.min()) / (img.max() - img.min()) * 255).astype(np.uint8)
    est = estimate(img)
    assert not est.confident and est.reasons


def test_aerial_is_refused_or_right():
    from zoomcorr.demo import sample_path
    from zoomcorr.host.imageio import read_image
    true = DivisionModel(-1.5e-6, 330.0, 245.0)
    img = distort_image(read_image(sample_path("aero1.jpg")), true)
    est = estimate(img)
    assert (not est.confident) or checkpoint_rmse(true, est.model, 640, 480) <= 2.0


def test_lines_lost_when_regrouped_are_a_refusal_not_an_error():
    # texture of an aerial photo grouped into two lines that the fitted model no longer holds
    # (the search benchmark's syn2c case at centre offset (-8, 5) once raised a ValueError)
    from zoomcorr.demo import sample_path
    from zoomcorr.host.imageio import read_image
    from zoomcorr.perf.search_bench import aerial_frame
    img = aerial_frame(DivisionModel(-1e-6, 319.5 - 8, 239.5 + 5), read_image(sample_path("aero1.jpg")))
    est = estimate(img, pattern="none")
    assert not est.confident and est.reasons


def test_checkpoint_rmse_eq13():
    a = DivisionModel(0.0, 10, 10)
    b = DivisionModel(0.0, 10, 10)
    assert checkpoint_rmse(a, b, 64, 48) == 0
    # a pure shift cannot happen in the model, but a k1 change is measured in px
    c = DivisionModel(-1e-5, 10, 10)
    assert checkpoint_rmse(a, c, 64, 48) > 0.1


def test_cli_estimate_json(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    import cv2
    true = DivisionModel(-1e-6, 330.0, 232.0)
    p = tmp_path / "board.png"
    cv2.imwrite(str(p), render_distorted(board, true, 640, 480, noise=1.0))
    exe = str(Path(sys.executable).parent / "zoomcorr")
    r = subprocess.run([exe, "estimate", str(p), "--json", "--save-diagnostics", str(tmp_path / "d")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("k1", "k2", "model", "xc", "yc", "votes", "lines", "inliers", "confident", "seconds"):
        assert key in d
    assert d["confident"] and d["model"] in ("k1", "k1k2")
    got = DivisionModel(d["k1"], d["xc"], d["yc"], d["k2"])
    assert checkpoint_rmse(true, got, 640, 480) < 0.25
    assert "board.png: chessboard" in r.stderr
    for name in ("edges.png", "lines.png", "corrected.png", "votes_k1.png"):
        assert (tmp_path / "d" / name).stat().st_size > 1000
    # the search's progress, into a log that is not a terminal: whole lines, no carriage returns
    r = subprocess.run([exe, "estimate", str(p), "--pattern", "none"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and r.stderr.count("search level") == 1, r.stderr


def test_estimate_two_parameters():
    """A lens with a second coefficient: the refinement fits k2 and the criterion keeps it."""
    r = np.hypot(319.5, 239.5)
    true = DivisionModel(-0.45 / r ** 2, 327.0, 236.0, k2=0.2 / r ** 4)
    img = render_distorted(board, true, 640, 480, noise=1.0)
    est = estimate(img)
    assert est.confident, est.reasons
    assert est.model_kind == "k1k2" and est.k2 != 0 and est.bic_gain > 0
    assert checkpoint_rmse(true, est.model, 640, 480) < 0.25
    d = est.to_dict()
    assert d["model"] == "k1k2" and d["k2"] == est.k2
    # the one-parameter answer on the same image is worse
    one = DivisionModel(-0.45 / r ** 2, 327.0, 236.0)
    assert checkpoint_rmse(true, one, 640, 480) > 4 * checkpoint_rmse(true, est.model, 640, 480)


def test_estimate_at_reduced_size(monkeypatch):
    """Frames over MAX_SIDE are estimated reduced and the answer scaled back to their pixels."""
    import zoomcorr.calib.observe as observe_mod

    true = DivisionModel(-1.2e-6, 330.0, 232.0)
    img = render_distorted(board, true, 640, 480, noise=1.0)
    monkeypatch.setattr(observe_mod, "MAX_SIDE", 400)
    est = estimate(img, pattern="none")   # the edges path (a chessboard's corners are found at full size)
    assert est.reduced_by == 2.0 and (est.width, est.height) == (640, 480)
    assert est.confident, est.reasons
    assert checkpoint_rmse(true, est.model, 640, 480) < 0.5


def test_scaled_model_is_the_same_lens():
    m = DivisionModel(-1.2e-6, 330.0, 232.0, k2=3e-13)
    s = m.scaled(2.0)
    p = np.array([[10.0, 20.0], [600.0, 400.0], [320.0, 240.0]])
    np.testing.assert_allclose(s.undistort_points((p + 0.5) * 2 - 0.5), (m.undistort_points(p) + 0.5) * 2 - 0.5,
                               atol=1e-9)
