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
    """docs/paper-errata.md: the paper's eq. (7) root is negative for k1 < 0; ours is the positive one."""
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


# -- the second coefficient ---------------------------------------------------------------

def k1k2_model(a, b, centre=(359.5, 287.5), w=W, h=H):
    """k1 = a / R^2, k2 = b / R^4, R the frame's largest radius."""
    r = DivisionModel(0, *centre).r_max(w, h)
    return DivisionModel(a / r ** 2, *centre, k2=b / r ** 4)


@pytest.mark.parametrize("ab", [(-0.6, 0.2), (-0.2, -0.3), (0.3, -0.4), (0.2, 0.15), (0.0, -0.5), (-0.9, 0.5)])
@pytest.mark.parametrize("centre", [(359.5, 287.5), (300.0, 250.0)])
def test_round_trip_k2(ab, centre):
    """distort_points inverts undistort_points to 1e-6 px over the frame (safeguarded Newton)."""
    m = k1k2_model(*ab, centre).check_domain(W, H)
    pd = frame_points()
    back = m.distort_points(m.undistort_points(pd))
    assert np.abs(back - pd).max() < 1e-6


def test_k2_zero_is_the_one_parameter_model_bit_for_bit():
    pts = frame_points()
    for k1 in (-2e-6, 3e-7):
        a, b = DivisionModel(k1, 350.2, 280.7), DivisionModel(k1, 350.2, 280.7, k2=0.0)
        u = a.undistort_points(pts)
        assert np.array_equal(u, b.undistort_points(pts))
        assert np.array_equal(a.distort_points(u), b.distort_points(u))
        assert np.array_equal(a.undistort_normals(pts, np.tile([0.6, 0.8], (len(pts), 1))),
                              b.undistort_normals(pts, np.tile([0.6, 0.8], (len(pts), 1))))


def test_k2_domain():
    # a pole inside the frame (k2 < 0 pulls the denominator to zero)
    with pytest.raises(DomainError, match=r"denominator .* reaches 0 at r = .* expected beyond"):
        k1k2_model(-0.8, -0.5).check_domain(W, H)
    # the corrected radius folds back (strong pincushion)
    with pytest.raises(DomainError, match=r"stops growing at r = "):
        k1k2_model(0.4, 0.4).check_domain(W, H)
    # k2 can carry a model past the one-parameter limit: |a| > 1 with the fold or pole beyond r_max
    k1k2_model(-1.2, 0.5).check_domain(W, H)
    with pytest.raises(DomainError):
        k1k2_model(-1.2, 0.0).check_domain(W, H)


def test_k2_radial_limit_matches_a_scan():
    for ab in [(-0.6, 0.2), (0.3, -0.4), (0.2, 0.3), (-0.3, -0.3)]:
        m = k1k2_model(*ab)
        r = np.linspace(0, 5 * m.r_max(W, H), 400001)
        d = m.denominator(r * r)
        g = np.where(d > 0, r / np.where(d > 0, d, 1), np.inf)
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero((np.diff(g) <= 0) | ~np.isfinite(g[1:]))
        assert bad.size
        assert abs(r[bad[0]] - m.radial_limit()) <= 2 * (r[1] - r[0])


def test_k2_no_source_beyond_the_fold():
    m = k1k2_model(0.2, 0.25).check_domain(W, H)
    r_lim = m.radial_limit()
    top = r_lim / m.denominator(r_lim ** 2)
    c = m.centre
    out = m.distort_points([c + [top * 1.01, 0], c + [top * 0.99, 0]], invalid="nan")
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()
    with pytest.raises(DomainError, match="no source"):
        m.distort_points([c + [top * 1.01, 0]])


def test_k2_normals_follow_the_jacobian():
    """undistort_normals: the normal of a short segment's image, by finite differences."""
    m = k1k2_model(-0.5, 0.3, (340.0, 300.0))
    rng = np.random.default_rng(2)
    p = rng.random((50, 2)) * [W - 1, H - 1]
    ang = rng.random(50) * np.pi
    tangent = np.column_stack([np.cos(ang), np.sin(ang)])
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    h = 1e-4
    tu = m.undistort_points(p + h * tangent) - m.undistort_points(p - h * tangent)
    want = np.column_stack([-tu[:, 1], tu[:, 0]])
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    got = m.undistort_normals(p, normal)
    assert np.abs(np.abs(np.sum(got * want, axis=1)) - 1).max() < 1e-9


def test_a_normalised_k1_gets_a_hint_about_units():
    """k1 = -0.25 (a normalised coefficient, as other tools use): the domain error says k1 is in px^-2."""
    with pytest.raises(DomainError, match=r"k1 is in px\^-2; a k1 of -0.25 in units of the half-diagonal is"):
        DivisionModel(-0.25, 359.5, 287.5).check_domain(720, 576)
    with pytest.raises(DomainError) as info:
        DivisionModel(-9e-6, 359.5, 287.5).check_domain(720, 576)
    assert "half-diagonal" not in str(info.value)
