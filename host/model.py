"""The one-parameter division model of radial distortion (paper eq. 3).

Conventions: pixel (0, 0) is the centre of the top-left pixel, x right, y
down. Point arrays are ``(..., 2)`` float64 of ``(x, y)``. ``k1`` is in px^-2
(negative: barrel, positive: pincushion), the centre ``(xc, yc)`` in px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DomainError, InputError
from .pixels import check_finite_number


def _as_points(pts, name="pts"):
    arr = np.asarray(pts, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise InputError(f"{name} must be an array of (x, y) pairs, shape (N, 2), got shape {arr.shape}")
    return arr


def inverse_radial_scale(k1, ru2):
    """Ratio ``r_d / r_u`` of the inverse map, for squared undistorted radii ``ru2``.

    Solves eq. (4), ``r_u = r_d / (1 + k1 r_d^2)``, for ``r_d``. The paper's
    eq. (7) takes the negative root for barrel distortion (NOTES.md); the root
    used here, ``r_d = 2 r_u / (1 + sqrt(1 - 4 k1 r_u^2))``, is the positive
    one for every sign of ``k1``, needs no division by ``k1`` or ``r_u``, and
    does not cancel near ``k1 = 0``.

    Returns NaN where no source exists (``k1 > 0`` and ``ru2 > 1 / (4 k1)``).
    """
    disc = 1.0 - 4.0 * k1 * np.asarray(ru2, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0.0, 2.0 / (1.0 + np.sqrt(np.maximum(disc, 0.0))), np.nan)


@dataclass(frozen=True)
class DivisionModel:
    """Radial distortion ``x_u = c + (x_d - c) / (1 + k1 r_d^2)`` (paper eq. 3).

    Parameters
    ----------
    k1 : float
        Distortion coefficient in px^-2; negative for barrel, positive for
        pincushion. About 1e-7 for a 720x576 frame.
    xc, yc : float
        Distortion centre in pixels, (x, y) order, pixel (0, 0) being the
        centre of the top-left pixel.

    Notes
    -----
    The model is valid over a frame of ``width x height`` pixels when
    ``|k1| < 1 / r_max^2``, ``r_max`` being the largest distance from the
    centre to the frame's border (see :meth:`check_domain`). For ``k1 < 0``
    this keeps ``1 + k1 r_d^2 > 0`` (the pole); for ``k1 > 0`` it keeps the
    forward map monotonic in ``r_d`` (eq. 9). For ``k1 > 0`` an undistorted
    point has a source only where ``r_u^2 <= 1 / (4 k1)``.
    """

    k1: float
    xc: float
    yc: float

    def __post_init__(self):
        for name in ("k1", "xc", "yc"):
            object.__setattr__(self, name, check_finite_number(name, getattr(self, name)))

    @property
    def centre(self):
        """The distortion centre as a float64 array ``(xc, yc)``."""
        return np.array([self.xc, self.yc])

    # -- the domain -------------------------------------------------------
    def r_max(self, width, height):
        """Largest distance (px) from the centre to a pixel centre of the frame."""
        dx = max(abs(self.xc), abs(width - 1 - self.xc))
        dy = max(abs(self.yc), abs(height - 1 - self.yc))
        return math.hypot(dx, dy)

    def k1_limit(self, width, height):
        """``K_max = 1 / r_max^2``: the model is valid for ``|k1| < K_max`` (eq. 9 and the pole)."""
        return float(self.k1_limits(self.xc, self.yc, width, height))

    @staticmethod
    def k1_limits(xc, yc, width, height):
        """:meth:`k1_limit` for many centres at once.

        Parameters
        ----------
        xc, yc : array_like of float
            Centres (px), broadcast together.
        width, height : int
            Frame size (px).

        Returns
        -------
        ndarray of float64
            ``1 / r_max^2`` per centre (inf where r_max is 0).
        """
        xc, yc = np.asarray(xc, np.float64), np.asarray(yc, np.float64)
        dx = np.maximum(np.abs(xc), np.abs(width - 1 - xc))
        dy = np.maximum(np.abs(yc), np.abs(height - 1 - yc))
        r2 = dx * dx + dy * dy
        with np.errstate(divide="ignore"):
            return np.where(r2 == 0, np.inf, 1.0 / r2)

    def check_domain(self, width, height):
        """Raise :class:`DomainError` unless the model is valid over a ``width x height`` frame.

        The centre must lie inside the frame and ``|k1|`` below
        :meth:`k1_limit`. Returns the model, so calls can be chained.
        """
        if not (0 <= self.xc <= width - 1 and 0 <= self.yc <= height - 1):
            raise DomainError(
                f"distortion centre ({self.xc:g}, {self.yc:g}) lies outside the "
                f"{width}x{height} frame; expected 0 <= xc <= {width - 1}, 0 <= yc <= {height - 1}")
        kmax = self.k1_limit(width, height)
        if not abs(self.k1) < kmax:
            raise DomainError(
                f"k1 = {self.k1:.6g} px^-2 is outside the model's domain for a {width}x{height} frame "
                f"with centre ({self.xc:g}, {self.yc:g}): expected |k1| < 1/r_max^2 = {kmax:.6g}")
        return self

    # -- points -----------------------------------------------------------
    def undistort_points(self, pts):
        """Map distorted points to undistorted ones (eq. 3).

        Parameters
        ----------
        pts : array_like, shape (N, 2) or (2,)
            Distorted points, (x, y) in pixels.

        Returns
        -------
        ndarray, float64, same shape as ``pts``
            Undistorted points, (x, y) in pixels.

        Raises
        ------
        DomainError
            If a point lies at or beyond the model's pole (``1 + k1 r_d^2 <= 0``).
        """
        p = _as_points(pts)
        d = p - self.centre
        denom = 1.0 + self.k1 * np.sum(d * d, axis=-1, keepdims=True)
        if np.any(denom <= 0) or not np.all(np.isfinite(p)):
            bad = int(np.sum(~(denom > 0)))
            raise DomainError(
                f"{bad} point(s) are not finite or lie beyond the pole of k1 = {self.k1:.6g} "
                f"(need 1 + k1 r_d^2 > 0, i.e. r_d < {1 / math.sqrt(-self.k1) if self.k1 < 0 else math.inf:.6g} px)")
        return self.centre + d / denom

    def undistort_normals(self, pts, normals):
        """Transform unit normals of curves through distorted points (the twin of ``undistort_edge``).

        Normals transform with the inverse transpose of the Jacobian of eq. (3):
        ``J = g I + h d d^T`` with ``g = 1 / (1 + k1 r_d^2)``, ``h = -2 k1 g^2``
        and ``d = p - c``; J is symmetric, so ``n_u ~ n - h (d.n) / (g + h r^2) d``.

        Parameters
        ----------
        pts : array_like, shape (N, 2)
            Distorted points, (x, y) px.
        normals : array_like, shape (N, 2)
            Unit normals (nx, ny) at those points.

        Returns
        -------
        ndarray, float64, shape (N, 2)
            Unit normals of the undistorted curves at the undistorted points.
        """
        p, n = _as_points(pts), _as_points(normals, "normals")
        d = p - self.centre
        r2 = np.sum(d * d, axis=-1, keepdims=True)
        g = 1.0 / (1.0 + self.k1 * r2)
        h = -2.0 * self.k1 * g * g
        m = n - h * np.sum(d * n, axis=-1, keepdims=True) / (g + h * r2) * d
        return m / np.linalg.norm(m, axis=-1, keepdims=True)

    def distort_points(self, pts, invalid="raise"):
        """Map undistorted points to distorted ones (the inverse of eq. 3).

        Uses the positive root for every sign of ``k1`` (see
        :func:`inverse_radial_scale`; the paper's eq. 7 is misprinted).

        Parameters
        ----------
        pts : array_like, shape (N, 2) or (2,)
            Undistorted points, (x, y) in pixels.
        invalid : {"raise", "nan"}
            What to do with points that have no source (``k1 > 0`` and
            ``r_u^2 > 1 / (4 k1)``): raise :class:`DomainError`, or return NaN.

        Returns
        -------
        ndarray, float64, same shape as ``pts``
            Distorted points, (x, y) in pixels.
        """
        if invalid not in ("raise", "nan"):
            raise InputError(f"invalid must be 'raise' or 'nan', got {invalid!r}")
        p = _as_points(pts)
        d = p - self.centre
        s = inverse_radial_scale(self.k1, np.sum(d * d, axis=-1, keepdims=True))
        if invalid == "raise" and (np.any(np.isnan(s)) or not np.all(np.isfinite(p))):
            bad = int(np.sum(np.isnan(s)))
            raise DomainError(
                f"{bad} point(s) have no source: for k1 = {self.k1:.6g} > 0 an undistorted point needs "
                f"r_u <= 1/(2 sqrt(k1)) = {0.5 / math.sqrt(self.k1):.6g} px from the centre")
        return self.centre + s * d

    def __repr__(self):
        return f"DivisionModel(k1={self.k1:.6g}, xc={self.xc:.6g}, yc={self.yc:.6g})"
