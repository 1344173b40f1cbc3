"""The kernel against an independent reference: eq. (3) inverted numerically,
resampled with OpenCV's remap, on a real photo."""

import cv2
import numpy as np
import pytest

from zoomcorr import Corrector, DivisionModel
from zoomcorr.demo import SAMPLE_K1, sample_path
from zoomcorr.host.imageio import read_image


def eq3_inverse_map(model, width, height, iterations=80):
    """For every output pixel (x_u, y_u), the distorted source, by bisection in float64.

    Independent of zoomcorr's inverse (closed form, table, Newton): r_d solves
    r_d / (1 + k1 r_d^2 + k2 r_d^4) = r_u on [0, r_top], where that function increases;
    r_top is found by scanning the radius, not from the model's formulas. Pixels whose
    r_u lies beyond the function's value at r_top get a source outside the frame.
    """
    xu, yu = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    dx, dy = xu - model.xc, yu - model.yc
    ru = np.hypot(dx, dy)
    k1, k2 = model.k1, model.k2

    def g(r):
        return r / (1 + k1 * r ** 2 + k2 * r ** 4)

    # the increasing branch: scan out to 4 frame diagonals, stop before g stops growing
    scan = np.linspace(0, 4 * np.hypot(width, height), 200001)
    den = 1 + k1 * scan ** 2 + k2 * scan ** 4
    gs = np.where(den > 0, scan / np.where(den > 0, den, 1), np.inf)
    with np.errstate(invalid="ignore"):
        stop = np.flatnonzero((np.diff(gs) <= 0) | ~np.isfinite(gs[1:]))
    r_top = scan[stop[0]] if len(stop) else scan[-1]
    lo, hi = np.zeros_like(ru), np.full_like(ru, r_top)
    for _ in range(iterations):
        mid = (lo + hi) / 2
        below = g(mid) < ru
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    rd = (lo + hi) / 2
    scale = np.divide(rd, ru, out=np.ones_like(ru), where=ru > 0)
    mapx, mapy = model.xc + scale * dx, model.yc + scale * dy
    none = ru > g(r_top)
    mapx[none] = mapy[none] = -10
    return mapx.astype(np.float32), mapy.astype(np.float32)


@pytest.mark.parametrize("k1,k2,centre_shift", [(SAMPLE_K1, 0, (0, 0)), (SAMPLE_K1 / 2, 0, (12.3, -7.9)),
                                                (6e-7, 0, (-5.5, 4.25)), (SAMPLE_K1, 1e-12, (4.5, -3.0)),
                                                (-2e-7, -1e-12, (-8.0, 6.5)), (4e-7, -1e-12, (3.0, 2.0))])
def test_matches_opencv_remap_on_real_photo(k1, k2, centre_shift):
    img = read_image(sample_path())
    h, w = img.shape[:2]
    m = DivisionModel(k1, (w - 1) / 2 + centre_shift[0], (h - 1) / 2 + centre_shift[1], k2).check_domain(w, h)
    mapx, mapy = eq3_inverse_map(m, w, h)
    ref = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    got = Corrector(img.shape, img.dtype)(img, m)
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert diff.max() <= 1, f"max diff {diff.max()} grey levels, {np.sum(diff > 1)} values over 1"
    assert np.mean(diff) < 0.01
