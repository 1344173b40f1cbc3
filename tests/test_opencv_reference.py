"""The kernel against an independent reference: eq. (3) inverted numerically,
resampled with OpenCV's remap, on a real photo."""

import cv2
import numpy as np
import pytest

from zoomcorr import Corrector, DivisionModel
from zoomcorr.demo import SAMPLE_K1, sample_path
from zoomcorr.host.imageio import read_image


def eq3_inverse_map(model, width, height, iterations=80):
    """For every output pixel (x_u, y_u), the distorted source, by bisection on eq. (4) in float64.

    Independent of zoomcorr's closed-form root: r_d solves r_d / (1 + k1 r_d^2) = r_u
    on the branch where that function increases (r_d < 1/sqrt(|k1|)). Pixels with no
    solution (k1 > 0, r_u > 1 / (2 sqrt(k1))) get a source outside the frame.
    """
    xu, yu = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    dx, dy = xu - model.xc, yu - model.yc
    ru = np.hypot(dx, dy)
    k1 = model.k1
    hi_r = 1 / np.sqrt(abs(k1)) if k1 != 0 else 1e9
    lo, hi = np.zeros_like(ru), np.full_like(ru, hi_r * (1 - 1e-12))
    for _ in range(iterations):
        mid = (lo + hi) / 2
        below = mid / (1 + k1 * mid ** 2) < ru
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    rd = (lo + hi) / 2
    scale = np.divide(rd, ru, out=np.ones_like(ru), where=ru > 0)
    mapx, mapy = model.xc + scale * dx, model.yc + scale * dy
    if k1 > 0:
        none = ru > 0.5 / np.sqrt(k1)
        mapx[none] = mapy[none] = -10
    return mapx.astype(np.float32), mapy.astype(np.float32)


@pytest.mark.parametrize("k1,centre_shift", [(SAMPLE_K1, (0, 0)), (SAMPLE_K1 / 2, (12.3, -7.9)),
                                             (6e-7, (-5.5, 4.25))])
def test_matches_opencv_remap_on_real_photo(k1, centre_shift):
    img = read_image(sample_path())
    h, w = img.shape[:2]
    m = DivisionModel(k1, (w - 1) / 2 + centre_shift[0], (h - 1) / 2 + centre_shift[1]).check_domain(w, h)
    mapx, mapy = eq3_inverse_map(m, w, h)
    ref = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    got = Corrector(img.shape, img.dtype)(img, m)
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert diff.max() <= 1, f"max diff {diff.max()} grey levels, {np.sum(diff > 1)} values over 1"
    assert np.mean(diff) < 0.01
