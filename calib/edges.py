"""Edge points for the parameter search (paper section 2.2, step 1).

Canny with thresholds taken from percentiles of the gradient magnitude, the
gradient direction at every edge point, and sub-pixel positions (the paper
uses whole pixels): each edge pixel is moved along its gradient to the vertex
of a parabola through the gradient magnitude at -1, 0 and +1 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..host.errors import InputError


@dataclass(frozen=True)
class Edges:
    """Edge points of an image.

    Attributes
    ----------
    points : ndarray, float64, shape (N, 2)
        Sub-pixel positions, (x, y) in pixels (pixel (0, 0) = centre of the
        top-left pixel).
    normals : ndarray, float64, shape (N, 2)
        Unit gradient directions (nx, ny): the edges' normals.
    strength : ndarray, float64, shape (N,)
        Gradient magnitude.
    coherence : ndarray, float64, shape (N,)
        How consistent the gradient direction is around the point (0..1,
        from the structure tensor over 7x7 px): near 1 on straight or gently
        curved edges, low on texture and corners.
    shape : (int, int)
        Image (height, width).
    """

    points: np.ndarray
    normals: np.ndarray
    strength: np.ndarray
    coherence: np.ndarray
    shape: tuple

    def __len__(self):
        return len(self.points)

    @classmethod
    def of_points(cls, points, shape):
        """Points without gradients (a chessboard's corners), for the fits that use positions only."""
        n = len(points)
        return cls(np.asarray(points, np.float64), np.zeros((n, 2)), np.ones(n), np.ones(n), tuple(shape))

    def subset(self, index):
        return Edges(self.points[index], self.normals[index], self.strength[index],
                     self.coherence[index], self.shape)


def area_reduced(image, factor):
    """``image`` reduced by the integer ``factor`` (area average, the size rounded down)."""
    import cv2

    h, w = image.shape[:2]
    return cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)


def to_frame_px(points, sx, sy):
    """(x, y) px found on a copy of a frame resampled by ``1 / sx``, ``1 / sy``, in the frame's pixels:
    pixel centres map as ``x + 0.5 = s (x' + 0.5)``."""
    return (np.asarray(points, np.float64) + 0.5) * [sx, sy] - 0.5


def to_gray_float(image):
    """A float32 gray image from a uint8/uint16/float image, gray or BGR(A)."""
    import cv2

    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.size == 0 or (img.ndim == 3 and img.shape[2] not in (1, 3, 4)):
        raise InputError(f"image must be HxW or HxWx1/3/4, got {img.dtype} {img.shape}")
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise InputError(f"image must be uint8, uint16 or float, got {img.dtype}")
    f = img.astype(np.float32)
    if img.dtype == np.uint16:
        f *= 255.0 / 65535.0
    if f.ndim == 3:
        f = f[:, :, 0] if f.shape[2] == 1 else cv2.cvtColor(f[:, :, :3], cv2.COLOR_BGR2GRAY)
    return f


def detect_edges(image, sigma=1.0, high_percentile=90.0, low_ratio=0.4, subpixel=True, border=3):
    """Canny edge points with gradient directions and sub-pixel positions.

    Parameters
    ----------
    image : ndarray, HxW or HxWxC
    sigma : float
        Gaussian smoothing before the gradients, px.
    high_percentile : float
        Canny's high threshold is this percentile of the gradient magnitude
        (paper: thresholds from a percentage of the gradient values).
    low_ratio : float
        Low threshold = ``low_ratio`` x high threshold.
    subpixel : bool
        Refine positions along the gradient (parabola through |grad|).
    border : int
        Edge pixels closer than this to the frame's border are dropped.

    Returns
    -------
    Edges
    """
    import cv2

    gray = to_gray_float(image)
    h, w = gray.shape
    if h < 16 or w < 16:
        raise InputError(f"image must be at least 16x16 for edge detection, got {w}x{h}")
    if sigma > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), sigma)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    mag = np.hypot(gx, gy)
    nonzero = mag[mag > 1e-3]
    if nonzero.size < 100:
        return Edges(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0), (h, w))
    high = float(np.percentile(nonzero, high_percentile))
    low = low_ratio * high
    # cv2.Canny on given derivatives: int16 dx, dy scaled so thresholds keep their meaning.
    scale = 1000.0 / max(high, 1e-6)
    dx = np.clip(gx * scale, -32767, 32767).astype(np.int16)
    dy = np.clip(gy * scale, -32767, 32767).astype(np.int16)
    canny = cv2.Canny(dx, dy, low * scale, high * scale, L2gradient=True)
    canny[:border, :] = 0
    canny[-border:, :] = 0
    canny[:, :border] = 0
    canny[:, -border:] = 0
    ys, xs = np.nonzero(canny)
    m0 = mag[ys, xs].astype(np.float64)
    nx = gx[ys, xs] / np.maximum(m0, 1e-12)
    ny = gy[ys, xs] / np.maximum(m0, 1e-12)
    px, py = xs.astype(np.float64), ys.astype(np.float64)
    if subpixel:
        mm = _bilinear(mag, px - nx, py - ny)
        mp = _bilinear(mag, px + nx, py + ny)
        denom = mm - 2 * m0 + mp
        off = np.where(denom < -1e-9, 0.5 * (mm - mp) / np.where(denom < -1e-9, denom, -1), 0.0)
        off = np.clip(off, -0.5, 0.5)
        px, py = px + off * nx, py + off * ny
    # structure-tensor coherence ((l1 - l2) / (l1 + l2))^2 over a 7x7 window
    jxx = cv2.boxFilter(gx * gx, -1, (7, 7))
    jyy = cv2.boxFilter(gy * gy, -1, (7, 7))
    jxy = cv2.boxFilter(gx * gy, -1, (7, 7))
    coh = ((jxx - jyy) ** 2 + 4 * jxy ** 2) / np.maximum((jxx + jyy) ** 2, 1e-12)
    return Edges(np.column_stack([px, py]), np.column_stack([nx, ny]).astype(np.float64), m0,
                 coh[ys, xs].astype(np.float64), (h, w))


def _bilinear(img, x, y):
    """Bilinear samples of ``img`` at (x, y), clamped to the frame."""
    h, w = img.shape
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ax, ay = x - x0, y - y0
    return ((1 - ax) * (1 - ay) * img[y0, x0] + ax * (1 - ay) * img[y0, x0 + 1]
            + (1 - ax) * ay * img[y0 + 1, x0] + ax * ay * img[y0 + 1, x0 + 1])
