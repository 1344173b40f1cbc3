"""The division model of radial distortion (paper eq. 3, with a second term).

    x_u = c + (x_d - c) / (1 + k1 r^2 + k2 r^4),   r = |x_d - c|

Conventions: pixel (0, 0) is the centre of the top-left pixel, x right, y
down. Point arrays are ``(..., 2)`` float64 of ``(x, y)``. ``k1`` is in px^-2
(negative: barrel, positive: pincushion), ``k2`` in px^-4, the centre
``(xc, yc)`` in px. With ``k2 = 0`` this is the paper's one-parameter model,
computed exactly as before (the same operations, so the same bits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DomainError, InputError
from .pixels import check_finite_number

#: Entries of the per-frame radial table the corrector's kernels interpolate
#: when k2 != 0 (uniform in r_u^2; see :meth:`DivisionModel.radial_table`).
#: Handed to the kernels as ``-D RADIAL_N``.
RADIAL_N = 256
#: Where k2 != 0, the CPU-tuned kernel computes the inverse map exactly at every NODE_STEP-th
#: output column, and between by quadratics through three of them where a test
#: at the interval's middle bounds their error at about NODE_TOLERANCE px (to
#: first order), exactly elsewhere (``zoomcorr.host.reference.node_displacement``).
#: Handed to that kernel as ``-D ZC_NODE_STEP`` and ``-D ZC_NODE_TOL2`` (squared).
NODE_STEP = 8
NODE_TOLERANCE = 1 / 256
#: The table stops where the map magnifies more than this (near a pole): its
#: pixels, far outside any useful output, take the fill.
MAX_TABLE_MAGNIFICATION = 16.0


def _as_points(pts, name="pts"):
    arr = np.asarray(pts, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise InputError(f"{name} must be an array of (x, y) pairs, shape (N, 2), got shape {arr.shape}")
    return arr


def inverse_radial_scale(k1, ru2):
    """Ratio ``r_d / r_u`` of the one-parameter inverse map, for squared undistorted radii ``ru2``.

    Solves eq. (4), ``r_u = r_d / (1 + k1 r_d^2)``, for ``r_d``. The paper's
    eq. (7) takes the negative root for barrel distortion (docs/paper-errata.md); the root
    used here, ``r_d = 2 r_u / (1 + sqrt(1 - 4 k1 r_u^2))``, is the positive
    one for every sign of ``k1``, needs no division by ``k1`` or ``r_u``, and
    does not cancel near ``k1 = 0``.

    Returns NaN where no source exists (``k1 > 0`` and ``ru2 > 1 / (4 k1)``).
    """
    disc = 1.0 - 4.0 * k1 * np.asarray(ru2, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0.0, 2.0 / (1.0 + np.sqrt(np.maximum(disc, 0.0))), np.nan)


def _evenly(stop, n):
    """``np.linspace(0, stop, n)``, the same numbers, without its overhead."""
    x = np.arange(n, dtype=np.float64) * (stop / (n - 1))
    x[-1] = stop
    return x


def _first_positive_root(c0, c1, c2):
    """Smallest u > 0 with c0 + c1 u + c2 u^2 = 0 (inf if none); c0 > 0."""
    if c2 == 0:
        return -c0 / c1 if c1 < 0 else math.inf
    disc = c1 * c1 - 4 * c2 * c0
    if disc < 0:
        return math.inf
    sq = math.sqrt(disc)
    # both roots without cancellation: q = -(c1 + sign(c1) sq) / 2
    q = -0.5 * (c1 + math.copysign(sq, c1))
    roots = [r for r in ((q / c2) if c2 else math.inf, (c0 / q) if q else math.inf) if r > 0]
    return min(roots) if roots else math.inf



def _normalised_hint(k1, width, height):
    """A hint when k1 looks normalised (as in tools that measure radii in units of the frame)."""
    if abs(k1) < 1e-3:
        return ""
    half_diag2 = (width * width + height * height) / 4.0
    return (f" (k1 is in px^-2; a k1 of {k1:g} in units of the half-diagonal is "
            f"{k1 / half_diag2:.4g} px^-2 on this frame)")


@dataclass(frozen=True)
class DivisionModel:
    """Radial distortion ``x_u = c + (x_d - c) / (1 + k1 r_d^2 + k2 r_d^4)`` (paper eq. 3, plus k2).

    Parameters
    ----------
    k1 : float
        Distortion coefficient in px^-2; negative for barrel, positive for
        pincushion. About 1e-7 for a 720x576 frame.
    xc, yc : float
        Distortion centre in pixels, (x, y) order, pixel (0, 0) being the
        centre of the top-left pixel.
    k2 : float, optional
        Second coefficient in px^-4 (0: the paper's one-parameter model).
        About 1e-13 for a 720x576 frame, 1e-15 at 1920x1080.

    Notes
    -----
    The model is valid over a frame when, out to the frame's largest radius
    ``r_max`` (centre to the farthest pixel centre), the denominator
    ``D(r) = 1 + k1 r^2 + k2 r^4`` stays positive (no pole) and the corrected
    radius ``r / D(r)`` keeps growing with ``r`` (the map is one-to-one):
    :meth:`check_domain`. With ``k2 = 0`` both say ``|k1| < 1 / r_max^2``
    (the pole for ``k1 < 0``, eq. 9 for ``k1 > 0``). An undistorted point has
    a source only where ``r_u`` is below the largest corrected radius, for
    ``k2 = 0, k1 > 0`` where ``r_u^2 <= 1 / (4 k1)``.
    """

    k1: float
    xc: float
    yc: float
    k2: float = 0.0

    def __post_init__(self):
        for name in ("k1", "xc", "yc", "k2"):
            object.__setattr__(self, name, check_finite_number(name, getattr(self, name)))

    @property
    def centre(self):
        """The distortion centre as a float64 array ``(xc, yc)``."""
        return np.array([self.xc, self.yc])

    @property
    def parameters(self):
        """``"k1"`` (the one-parameter model) or ``"k1k2"``."""
        return "k1" if self.k2 == 0 else "k1k2"

    # -- the radial map ---------------------------------------------------
    def denominator(self, r2):
        """``D = 1 + k1 r^2 + k2 r^4`` for squared distorted radii ``r2`` (for k2 = 0: ``1 + k1 r^2``)."""
        return 1.0 + self.k1 * r2 + self.k2 * r2 * r2

    def radial_stretch(self, r2, den=None):
        """``d r_u / d r_d = (1 - k1 r^2 - 3 k2 r^4) / D^2``, the map's stretch along the radius
        (``den``: :meth:`denominator` of ``r2`` where the caller has it)."""
        den = self.denominator(r2) if den is None else den
        return (1.0 - self.k1 * r2 - 3.0 * self.k2 * r2 * r2) / den ** 2

    def _limits(self):
        """(r_lim, pole): :meth:`radial_limit` and whether the pole (D = 0) sets it."""
        u_pole = _first_positive_root(1.0, self.k1, self.k2)
        u_fold = _first_positive_root(1.0, -self.k1, -3.0 * self.k2)
        u = min(u_pole, u_fold)
        return (math.sqrt(u) if math.isfinite(u) else math.inf), u_pole <= u_fold

    def radial_limit(self):
        """Largest distorted radius (px) up to which the model is one-to-one and has no pole.

        The first radius where ``D`` or ``1 - k1 r^2 - 3 k2 r^4`` (the
        numerator of :meth:`radial_stretch`) vanishes; ``inf`` if neither does.
        """
        return self._limits()[0]

    # -- the domain -------------------------------------------------------
    def r_max(self, width, height):
        """Largest distance (px) from the centre to a pixel centre of the frame."""
        return math.hypot(*self._farthest(width, height))

    def _farthest(self, width, height):
        """(dx, dy) from the centre to the frame's farthest pixel centre."""
        return (max(abs(self.xc), abs(width - 1 - self.xc)), max(abs(self.yc), abs(height - 1 - self.yc)))

    def k1_limit(self, width, height):
        """``K_max = 1 / r_max^2``: with k2 = 0 the model is valid for ``|k1| < K_max`` (eq. 9 and the pole).

        The scalar case of :meth:`k1_limits`, in the same operations (it is checked on every frame).
        """
        dx, dy = self._farthest(width, height)
        r2 = dx * dx + dy * dy
        return math.inf if r2 == 0 else 1.0 / r2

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

        The centre must lie inside the frame, and out to the frame's largest
        radius the denominator must stay positive and the corrected radius
        grow (see the class notes); with k2 = 0, ``|k1|`` below
        :meth:`k1_limit`. Returns the model, so calls can be chained.
        """
        if not (0 <= self.xc <= width - 1 and 0 <= self.yc <= height - 1):
            raise DomainError(
                f"distortion centre ({self.xc:g}, {self.yc:g}) lies outside the "
                f"{width}x{height} frame; expected 0 <= xc <= {width - 1}, 0 <= yc <= {height - 1}")
        if self.k2 == 0:
            kmax = self.k1_limit(width, height)
            if not abs(self.k1) < kmax:
                raise DomainError(
                    f"k1 = {self.k1:.6g} px^-2 is outside the model's domain for a {width}x{height} frame "
                    f"with centre ({self.xc:g}, {self.yc:g}): expected |k1| < 1/r_max^2 = {kmax:.6g}"
                    + _normalised_hint(self.k1, width, height))
            return self
        r_max, r_lim = self.r_max(width, height), self.radial_limit()
        if not r_lim > r_max:
            pole = self._limits()[1]
            why = "the denominator 1 + k1 r^2 + k2 r^4 reaches 0" if pole else \
                "the corrected radius r / (1 + k1 r^2 + k2 r^4) stops growing"
            raise DomainError(
                f"k1 = {self.k1:.6g} px^-2, k2 = {self.k2:.6g} px^-4 is outside the model's domain for a "
                f"{width}x{height} frame with centre ({self.xc:g}, {self.yc:g}): {why} at r = {r_lim:.1f} px, "
                f"expected beyond the frame's r_max = {r_max:.1f} px" + _normalised_hint(self.k1, width, height))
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
            If a point lies at or beyond the model's pole (``D <= 0``).
        """
        p = _as_points(pts)
        d = p - self.centre
        denom = self.denominator(np.sum(d * d, axis=-1, keepdims=True))
        if np.any(denom <= 0) or not np.all(np.isfinite(p)):
            bad = int(np.sum(~(denom > 0)))
            raise DomainError(
                f"{bad} point(s) are not finite or lie beyond the pole of k1 = {self.k1:.6g}, k2 = {self.k2:.6g} "
                f"(need 1 + k1 r_d^2 + k2 r_d^4 > 0, i.e. r_d < {self._pole_radius():.6g} px)")
        return self.centre + d / denom

    def _pole_radius(self):
        r_lim, pole = self._limits()
        return r_lim if pole else math.sqrt(_first_positive_root(1.0, self.k1, self.k2))

    def undistort_normals(self, pts, normals):
        """Transform unit normals of curves through distorted points (the twin of ``undistort_edge``).

        Normals transform with the inverse transpose of the Jacobian of eq. (3):
        ``J = g I + h d d^T`` with ``g = 1 / D``, ``h = 2 dg/d(r^2) =
        -2 (k1 + 2 k2 r^2) g^2`` and ``d = p - c``; J is symmetric, so
        ``n_u ~ n - h (d.n) / (g + h r^2) d``.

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
        g = 1.0 / self.denominator(r2)
        h = -2.0 * (self.k1 + 2.0 * self.k2 * r2) * g * g
        m = n - h * np.sum(d * n, axis=-1, keepdims=True) / (g + h * r2) * d
        return m / np.linalg.norm(m, axis=-1, keepdims=True)

    def inverse_scale(self, ru2):
        """Ratio ``r_d / r_u`` of the inverse map at squared undistorted radii ``ru2`` (NaN: no source).

        With k2 = 0 the closed form (:func:`inverse_radial_scale`). Otherwise
        the root of ``r_u D(r_d) = r_d`` on ``[0, radial_limit())``, where the
        corrected radius grows with ``r_d``: Newton from the closed form's root,
        safeguarded by a bracket (bisection where a step would leave it), to
        1e-13 of the radius. No source where ``r_u`` exceeds the largest corrected radius.
        """
        ru2 = np.asarray(ru2, dtype=np.float64)
        if self.k2 == 0:
            return inverse_radial_scale(self.k1, ru2)
        ru = np.sqrt(ru2)
        # with k2 != 0 the pole or the fold always comes at a finite radius
        r_lim, pole = self._limits()
        top = math.inf if pole else r_lim / self.denominator(r_lim * r_lim)  # largest corrected radius
        has = ru < top
        lo, hi = np.zeros_like(ru), np.full_like(ru, r_lim)
        s0 = inverse_radial_scale(self.k1, ru2)
        r = np.where(np.isfinite(s0), s0 * ru, 0.5 * (lo + hi))
        r = np.where((r > lo) & (r < hi), r, 0.5 * (lo + hi))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for _ in range(200):
                r2 = r * r
                den = self.denominator(r2)
                g = r / den
                below = g < ru
                lo, hi = np.where(below, r, lo), np.where(below, hi, r)
                step = (g - ru) / self.radial_stretch(r2)
                new = r - step
                new = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
                done = np.abs(new - r) <= 1e-13 * np.maximum(1.0, r)
                r = new
                if np.all(done | ~has):
                    break
            s = np.where(ru > 0, r / np.where(ru > 0, ru, 1.0), 1.0)
        return np.where(has, s, np.nan)

    def distort_points(self, pts, invalid="raise"):
        """Map undistorted points to distorted ones (the inverse of eq. 3).

        With k2 = 0 the closed-form positive root for every sign of ``k1``
        (see :func:`inverse_radial_scale`; the paper's eq. 7 is misprinted);
        otherwise a safeguarded Newton iteration (:meth:`inverse_scale`).

        Parameters
        ----------
        pts : array_like, shape (N, 2) or (2,)
            Undistorted points, (x, y) in pixels.
        invalid : {"raise", "nan"}
            What to do with points that have no source (beyond the largest
            corrected radius): raise :class:`DomainError`, or return NaN.

        Returns
        -------
        ndarray, float64, same shape as ``pts``
            Distorted points, (x, y) in pixels.
        """
        if invalid not in ("raise", "nan"):
            raise InputError(f"invalid must be 'raise' or 'nan', got {invalid!r}")
        p = _as_points(pts)
        d = p - self.centre
        s = self.inverse_scale(np.sum(d * d, axis=-1, keepdims=True))
        if invalid == "raise" and (np.any(np.isnan(s)) or not np.all(np.isfinite(p))):
            bad = int(np.sum(np.isnan(s)))
            if self.k2 == 0:
                raise DomainError(
                    f"{bad} point(s) have no source: for k1 = {self.k1:.6g} > 0 an undistorted point needs "
                    f"r_u <= 1/(2 sqrt(k1)) = {0.5 / math.sqrt(self.k1):.6g} px from the centre")
            raise DomainError(f"{bad} point(s) have no source: they lie beyond the largest corrected radius "
                              f"of k1 = {self.k1:.6g}, k2 = {self.k2:.6g}")
        return self.centre + s * d

    def cropped(self, x0, y0):
        """The same lens on the part of the frame whose top-left pixel is ``(x0, y0)``."""
        return DivisionModel(self.k1, self.xc - x0, self.yc - y0, self.k2)

    def scaled(self, sx, sy=None):
        """The same lens on the frame resampled by ``sx`` (and ``sy``, default ``sx``): pixel
        centres map as ``x' + 0.5 = s (x + 0.5)``, k1 scales by ``1 / s^2``, k2 by ``1 / s^4``.

        The radial model needs one scale; ``sy`` may differ from ``sx`` only by the rounding
        of a frame size (under 1 %), and their mean is used for the coefficients.
        """
        sy = sx if sy is None else sy
        if not (sx > 0 and sy > 0) or abs(sx / sy - 1) > 0.01:
            raise InputError(f"a frame can be rescaled by one factor, got {sx:g} x {sy:g}")
        s = 0.5 * (sx + sy)
        return DivisionModel(self.k1 / s ** 2, (self.xc + 0.5) * sx - 0.5, (self.yc + 0.5) * sy - 0.5,
                             self.k2 / s ** 4)

    # -- the kernels' radial table -----------------------------------------
    def radial_table(self, width, height, n=RADIAL_N):
        """The inverse map as the corrector's kernels interpolate it when ``k2 != 0``.

        ``t(r_u^2) = r_d / r_u - 1`` at ``n`` squared radii evenly spaced from 0
        to the corrected radius of the largest distorted radius any sample of
        a ``width x height`` frame can use (the box ``(-1, w) x (-1, h)``, or
        the model's one-to-one limit if nearer, or near a pole where the map
        magnifies ``MAX_TABLE_MAGNIFICATION`` times). The kernel interpolates it
        linearly in ``r_u^2`` and takes one Newton step on
        ``t = k1 r_u^2 (1+t)^2 + k2 r_u^4 (1+t)^4``; beyond the table's end a
        pixel has no source (its source would lie outside the frame).

        Returns
        -------
        table : ndarray, float32, shape (n,)
        ru2_scale : float
            ``(n - 1) / r_u^2`` at the table's end: a squared radius times it
            is a position in the table.
        """
        dx = max(self.xc + 1, width - self.xc)
        dy = max(self.yc + 1, height - self.yc)
        r_lim, pole = self._limits()
        r_top = min(math.hypot(dx, dy), r_lim)
        if pole:  # near a pole the corrected radius runs away: stop where D = 1/16 (a 16x magnification)
            r_top = min(r_top, math.sqrt(_first_positive_root(1.0 - 1.0 / MAX_TABLE_MAGNIFICATION, self.k1, self.k2)))
        ru_top = r_top / self.denominator(r_top * r_top)
        ru2 = _evenly(ru_top * ru_top, n)
        ru = np.sqrt(ru2)
        # r_d at the nodes: the forward map sampled densely and inverted by
        # interpolation (it grows with r_d up to r_top), then Newton steps.
        # A table is made for every frame whose zoom moves: each step takes
        # the denominator once and no np.clip (a third less time).
        rd_grid = _evenly(r_top, 2 * n)
        rd = np.interp(ru, rd_grid / self.denominator(rd_grid * rd_grid), rd_grid)
        for _ in range(3):
            r2 = rd * rd
            den = self.denominator(r2)
            rd = np.minimum(np.maximum(rd - (rd / den - ru) / self.radial_stretch(r2, den), 0.0), r_top)
        s = np.ones(n)
        s[1:] = rd[1:] / ru[1:]
        table = (s - 1.0).astype(np.float32)
        return table, float((n - 1) / (ru_top * ru_top))

    def __repr__(self):
        k2 = f", k2={self.k2:.6g}" if self.k2 else ""
        return f"DivisionModel(k1={self.k1:.6g}, xc={self.xc:.6g}, yc={self.yc:.6g}{k2})"
