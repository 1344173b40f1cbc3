"""The division model on points: eq. 3, its inverse, the domain."""

import math

import numpy as np
import pytest

from zoomcorr import DivisionModel, DomainError, InputError
from zoomcorr.host.model import inverse_radial_scale

W, H = 720, 576


def frame_points(w=W, h=H, n=4000, seed=1):
    rng = np.random.default_rng(seed)
    pts = rng.random((n, 2)) * [w - 1, h - 1]
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    return np.concatenate([pts, corners])


@pytest.mark.parametrize("frac", [-0.99, -0.6, -0.1, -1e-4, 0.0, 1e-4, 0.1, 0.6, 0.99])
@pytest.mark.parametrize("centre", [(359.5, 287.5), (336.9, 316.5), (300.0, 250.0)])
def test_round_trip_over_domain(frac, centre):
    m0 = DivisionModel(0.0, *centre)
    kmax = m0.k1_limit(W, H)
    m = DivisionModel(frac * kmax, *centre).check_domain(W, H)
    pd = frame_points()
    pu = m.undistort_points(pd)
    back = m.distort_points(pu)
    err = np.abs(back - pd).max()
    assert err < 1e-6, f"round trip error {err} px for k1 = {m.k1}"
    # and the other way, from undistorted points of the frame's image
    again = m.undistort_points(m.distort_points(pu))
    assert np.abs(again - pu).max() < 1e-6 * max(1.0, np.abs(pu).max() / 1e3)


def test_eq3_by_hand():
    m = DivisionModel(-1e-6, 320, 240)
    # a point 100 px right of the centre: r_d^2 = 1e4, 1 + k1 r^2 = 0.99
    np.testing.assert_allclose(m.undistort_points([420.0, 240.0]), [320 + 100 / 0.99, 240.0])


def test_positive_root_for_every_sign():
    """NOTES.md: the paper's eq. (7) root is negative for k1 < 0; ours is the positive one."""
    ru = 300.0
    for k1 in (-2e-6, -1e-7, 1e-7, 2e-6):
        s = inverse_radial_scale(k1, ru * ru)
        rd = float(s * ru)
        assert rd > 0
        assert math.isclose(rd / (1 + k1 * rd * rd), ru, rel_tol=1e-12)  # eq. (4)
        eq6 = (1 - math.sqrt(1 - 4 * k1 * ru * ru)) / (2 * k1 * ru)
        assert math.isclose(rd, eq6, rel_tol=1e-9)
        eq7 = (1 + math.sqrt(1 - 4 * k1 * ru * ru)) / (2 * k1 * ru)
        if k1 < 0:
            assert eq7 < 0  # the misprinted root
    assert inverse_radial_scale(0.0, 1e6) == 1.0
    assert inverse_radial_scale(-1e-6, 0.0) == 1.0


def test_no_source_beyond_limit_for_pincushion():
    m = DivisionModel(1e-6, 0.0, 0.0)
    limit = 0.5 / math.sqrt(m.k1)  # r_u^2 = 1 / (4 k1)
    assert np.isfinite(m.distort_points([[limit * 0.999, 0.0]])).all()
    with pytest.raises(DomainError, match="no source"):
        m.distort_points([[limit * 1.001, 0.0]])
    assert np.isnan(m.distort_points([[limit * 1.001, 0.0]], invalid="nan")).all()


def test_domain_limit():
    m = DivisionModel(0.0, 359.5, 287.5)
    kmax = m.k1_limit(W, H)
    assert math.isclose(kmax, 1 / (359.5 ** 2 + 287.5 ** 2))
    DivisionModel(0.999 * kmax, 359.5, 287.5).check_domain(W, H)
    DivisionModel(-0.999 * kmax, 359.5, 287.5).check_domain(W, H)
    for k1 in (kmax, -kmax, 2 * kmax, -5 * kmax):
        with pytest.raises(DomainError, match=r"k1 = .* outside the model's domain"):
            DivisionModel(k1, 359.5, 287.5).check_domain(W, H)
    with pytest.raises(DomainError, match="centre"):
        DivisionModel(0.0, -3, 10).check_domain(W, H)


def test_pole():
    m = DivisionModel(-1e-4, 0, 0)  # pole at r_d = 100
    with pytest.raises(DomainError, match="pole"):
        m.undistort_points([[150.0, 0.0]])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "abc", None])
def test_bad_parameters(bad):
    with pytest.raises(InputError):
        DivisionModel(bad, 1, 1)
    with pytest.raises(InputError):
        DivisionModel(0, bad, 1)


def test_bad_points():
    m = DivisionModel(0, 1, 1)
    with pytest.raises(InputError, match=r"shape \(N, 2\)"):
        m.undistort_points(np.zeros((4, 3)))


def test_k1_limits_vectorised_matches_scalar():
    rng = np.random.default_rng(3)
    xs, ys = rng.uniform(0, W - 1, 50), rng.uniform(0, H - 1, 50)
    got = DivisionModel.k1_limits(xs, ys, W, H)
    want = [DivisionModel(0, x, y).k1_limit(W, H) for x, y in zip(xs, ys)]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert DivisionModel.k1_limits(0.0, 0.0, 1, 1) == np.inf
