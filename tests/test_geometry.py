"""Output geometries: same, full, crop, pinned."""

import numpy as np
import pytest

from zoomcorr import Corrector, DivisionModel, Geometry, InputError
from zoomcorr.host.geometry import border_points

W, H = 160, 120


def model(frac, dx=0.0, dy=0.0):
    c = ((W - 1) / 2 + dx, (H - 1) / 2 + dy)
    return DivisionModel(frac * DivisionModel(0, *c).k1_limit(W, H), *c)


def gaussian_dot(x, y, sigma=1.5):
    yy, xx = np.mgrid[0:H, 0:W]
    return np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2)).astype(np.float32)


def centroid(img):
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    wgt = np.clip(img - 0.05 * img.max(), 0, None)
    return np.array([(xx * wgt).sum() / wgt.sum(), (yy * wgt).sum() / wgt.sum()])


@pytest.mark.parametrize("frac", [-0.5, 0.5])
def test_same_shows_undistorted_point_at_its_own_coordinates(frac):
    """fit='same': output pixel (x, y) shows the undistorted point (x, y)."""
    m = model(frac, 3.0, -2.0)
    corr = Corrector((H, W), np.float32)
    for pd in ([40.0, 30.0], [120.5, 95.25], [82.0, 61.0]):
        pu = m.undistort_points(pd)
        # a small dot where the lens put it must show, corrected, at pu
        got = centroid(corr(gaussian_dot(*pd), m))
        assert np.abs(got - pu).max() < 0.15, f"dot at {pd} -> {got}, expected {pu}"


@pytest.mark.parametrize("frac", [-0.6, 0.6])
def test_full_holds_every_source_pixel(frac):
    m = model(frac, 4.0, 3.0)
    g = Geometry.full(m, W, H)
    u = m.undistort_points(border_points(W, H))
    assert u[:, 0].min() >= g.x0 and u[:, 1].min() >= g.y0
    assert u[:, 0].max() <= g.x0 + g.sx * (g.width - 1)
    assert u[:, 1].max() <= g.y0 + g.sy * (g.height - 1)
    # every source pixel lands on the canvas and is shown there (not fill)
    out = Corrector((H, W), np.float32, fit="full", fill=-1)(np.ones((H, W), np.float32), m)
    assert out.shape == g.shape
    yy, xx = np.mgrid[4:H - 4, 4:W - 4]  # rounding to an output pixel moves the source <= 2 px
    u = m.undistort_points(np.column_stack([xx.ravel(), yy.ravel()]).astype(float))
    cols = np.rint((u[:, 0] - g.x0) / g.sx).astype(int)
    rows = np.rint((u[:, 1] - g.y0) / g.sy).astype(int)
    assert (out[rows, cols] > 0).all()


def test_full_bounds_pincushion_come_from_edge_midpoints():
    """For pincushion the corrected border's extremes are not at the corners (docs/paper-errata.md)."""
    m = model(0.6)
    corners = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], float)
    cu = m.undistort_points(corners)
    g = Geometry.full(m, W, H)
    assert g.x0 < cu[:, 0].min() - 1 and g.y0 < cu[:, 1].min() - 1


@pytest.mark.parametrize("frac,dx,dy", [(-0.6, 0, 0), (0.6, 0, 0), (-0.5, 8, -5), (0.5, -7, 6)])
def test_crop_has_no_invalid_pixel_and_is_tight(frac, dx, dy):
    m = model(frac, dx, dy)
    g = Geometry.crop(m, W, H)
    assert g.shape == (H, W)
    out = Corrector((H, W), np.float32, fit="crop", fill=-1)(np.ones((H, W), np.float32), m)
    assert (out > 0).all(), "crop output holds a pixel with no source"
    # 2 % larger on every side: some pixel has no valid source
    grow = Geometry(W, H, g.x0 - 0.02 * g.sx * W, g.y0 - 0.02 * g.sy * H, g.sx * 1.04, g.sy * 1.04)
    out2 = Corrector((H, W), np.float32, fit=grow, fill=-1)(np.ones((H, W), np.float32), m)
    assert (out2 < 0).any()


def test_pinned_geometry_keeps_size_over_a_zoom_sweep():
    models = [model(f) for f in np.linspace(-0.6, 0.4, 7)]
    g = Geometry.crop(models, W, H, size=(200, 150))
    corr = Corrector((H, W), np.uint8, fit=g, fill=0)
    frame = np.full((H, W), 255, np.uint8)
    for m in models:
        out = corr(frame, m)
        assert out.shape == (150, 200)
        assert (out == 255).all()
    gf = Geometry.full(models, W, H)
    for m in models:
        u = m.undistort_points(border_points(W, H))
        assert u[:, 0].min() >= gf.x0 and u[:, 0].max() <= gf.x0 + gf.width - 1


def test_full_too_large_is_refused():
    m = model(-0.99)
    with pytest.raises(InputError, match="full canvas"):
        Geometry.full(m, W, H)
    g = Geometry.full(m, W, H, size=(320, 240))
    assert g.shape == (240, 320)


def test_bad_geometry():
    with pytest.raises(InputError):
        Geometry(0, 10)
    with pytest.raises(InputError):
        Geometry(10, 10, sx=-1)
    with pytest.raises(InputError, match="fit must be"):
        Corrector((H, W), np.uint8, fit="wide")


def test_the_one_coordinate_map():
    """point_map: pixel grid -> points through a model, both ways; remap_maps: OpenCV's maps of it."""
    from zoomcorr.host.geometry import pixel_grid, point_map, remap_maps

    m = DivisionModel(-4e-6, 30.2, 21.7)
    g = pixel_grid(61, 45, shift=(0.25, -0.5))
    assert g.shape == (45, 61, 2) and g[3, 7].tolist() == [7.25, 2.5]
    u = point_map(m, 61, 45)
    np.testing.assert_allclose(u.reshape(-1, 2), m.undistort_points(pixel_grid(61, 45).reshape(-1, 2)))
    d = point_map(m, 61, 45, to="distorted")
    np.testing.assert_allclose(m.undistort_points(d.reshape(-1, 2)), pixel_grid(61, 45).reshape(-1, 2), atol=1e-9)
    pin = DivisionModel(2e-4, 30, 22)                     # strong pincushion: corners without a source
    mx, my = remap_maps(point_map(pin, 61, 45, to="distorted"))
    assert mx.dtype == np.float32 and (mx[0, 0], my[0, 0]) == (-1.0, -1.0)
    with pytest.raises(InputError, match="undistorted' or 'distorted"):
        point_map(m, 4, 4, to="sideways")
