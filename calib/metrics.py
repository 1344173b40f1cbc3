"""Metrics between models: what benchmarks and tests score estimates with, and the fit's k2 test.

Differences in corrected position over the frame (up to a uniform scale and
shift), the paper's checkpoint RMSE (eq. 13, corrected), and the one-parameter
k1 closest to a two-parameter model.
"""

from __future__ import annotations

import numpy as np

from ..host.model import DivisionModel


def model_difference(a: DivisionModel, b: DivisionModel, width, height, step=32):
    """Largest difference (px) between two corrections over the frame, up to a uniform scale and shift.

    A uniform scale and shift of the corrected image change no line's
    straightness; what is left is what one model straightens and the other
    does not.
    """
    p = _grid(width, height, step)
    return points_difference(a.undistort_points(p), b.undistort_points(p))


def after_difference(residual: DivisionModel, model: DivisionModel, width, height, step=32):
    """Largest difference (px) that ``residual``, applied after ``model``'s correction, makes over the frame.

    ``residual`` acts on ``model``'s corrected coordinates (a check's residual
    distortion); it is evaluated where the frame's pixels land after ``model``,
    up to a uniform scale and shift as :func:`model_difference`.
    """
    u = model.undistort_points(_grid(width, height, step))
    return points_difference(residual.undistort_points(u), u)


def _grid(width, height, step):
    xs, ys = np.meshgrid(np.linspace(0, width - 1, max(2, width // step)),
                         np.linspace(0, height - 1, max(2, height // step)))
    return np.column_stack([xs.ravel(), ys.ravel()])


def points_difference(ua, ub):
    """Largest distance between two sets of corresponding points after the best uniform scale and shift."""
    ca, cb = ua.mean(axis=0), ub.mean(axis=0)
    da, db = ua - ca, ub - cb
    s = float(np.sum(da * db) / max(np.sum(db * db), 1e-300))
    return float(np.max(np.hypot(*(da - s * db).T)))


def projective_difference(a: DivisionModel, b: DivisionModel, width, height, step=32):
    """Largest difference (px) between two corrections over the frame, up to a homography: the part of
    :func:`model_difference` that bends lines. A homography keeps every line straight, so no plumb-line
    measurement can see what it accounts for (to first order, most of what a moved centre changes)."""
    import cv2

    p = _grid(width, height, step)
    ua, ub = a.undistort_points(p), b.undistort_points(p)
    c, s = ub.mean(axis=0), max(float(ub.std()), 1e-12)     # conditioned: the fit in units of the spread
    H, _ = cv2.findHomography((ub - c) / s, (ua - c) / s, 0)
    q = cv2.perspectiveTransform(((ub - c) / s)[None], H)[0] * s + c
    return float(np.max(np.hypot(*(q - ua).T)))


def radius_difference(corrected, truth):
    """Largest ``|s corrected - truth|`` over corresponding radii (px) at the least-squares uniform scale s:
    the radial counterpart of :func:`points_difference`."""
    corrected, truth = np.asarray(corrected, np.float64), np.asarray(truth, np.float64)
    s = float(np.dot(corrected, truth) / max(np.dot(corrected, corrected), 1e-300))
    return float(np.max(np.abs(s * corrected - truth)))


def checkpoint_rmse(true: DivisionModel, est: DivisionModel, width, height, step=16):
    """RMSE (px) between true and estimated undistortion of a grid of checkpoints.

    The paper's eq. (13), as corrected in docs/paper-errata.md:
    ``sqrt(mean((x_p - x_b)^2 + (y_p - y_b)^2))`` over checkpoints every
    ``step`` px of the distorted frame.
    """
    xs, ys = np.meshgrid(np.arange(0, width, step, dtype=float), np.arange(0, height, step, dtype=float))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    d = true.undistort_points(p) - est.undistort_points(p)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def equivalent_k1(model: DivisionModel, width, height, n=200):
    """The one-parameter k1 whose correction is closest to ``model``'s over the frame, up to a uniform scale.

    For comparing a two-parameter estimate with one-parameter tools: at its
    own centre, ``1 + k1 r^2`` is fitted (least squares over radii out to the
    farthest corner) to ``s (1 + k1' r^2 + k2' r^4)``, the scale ``s`` free.
    A one-parameter model returns its own k1.
    """
    if model.k2 == 0:
        return model.k1
    r2 = np.linspace(0.0, model.r_max(width, height), n) ** 2
    a, b = np.polyfit(r2, 1 + model.k1 * r2 + model.k2 * r2 * r2, 1)[::-1]
    return float(b / a)
