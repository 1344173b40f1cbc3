"""Zoom laws: distortion parameters as functions of the focal length.

A :class:`ZoomLaw` holds one curve per parameter (k1, k2, xc, yc) and the
calibrated focal range; :meth:`ZoomLaw.at` evaluates them for a frame. This is
the per-frame, in-flight half; fitting laws to samples is
:mod:`zoomcorr.calib`'s job. A law takes the variable of its zoom key
(:mod:`zoomcorr.host.zoomkey`): the focal length in millimetres by default,
the focal length in sensor widths for a law keyed by field of view, or a zoom
position.
"""

from __future__ import annotations

import bisect
import math
import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .errors import InputError
from .model import DivisionModel
from .pixels import check_finite_number
from .zoomkey import check_key, describe, describe_range, from_law


class FocalRangeWarning(UserWarning):
    """A focal length outside the calibrated range: the nearest end was used."""


@dataclass(frozen=True)
class Table:
    """Linear interpolation between samples (the paper's lookup table)."""

    focal_mm: tuple
    values: tuple
    kind: str = field(default="table", init=False)

    def __call__(self, f):
        return np.interp(f, self.focal_mm, self.values)

    def to_dict(self):
        return {"kind": "table", "focal_mm": list(self.focal_mm), "values": list(self.values)}


@dataclass(frozen=True)
class Polynomial:
    """``sum c_i x^(n-i)`` (highest power first) with ``x = f`` or ``x = 1/f``."""

    coeffs: tuple
    variable: str = "f"
    kind: str = field(default="polynomial", init=False)

    def __call__(self, f):
        x = np.asarray(f, dtype=np.float64)
        return np.polyval(self.coeffs, x if self.variable == "f" else 1.0 / x)

    def to_dict(self):
        return {"kind": "polynomial", "coeffs": list(self.coeffs), "variable": self.variable}


@dataclass(frozen=True)
class Rational:
    """``a / (f + b)^2 + c`` (paper eq. 16)."""

    a: float
    b: float
    c: float
    kind: str = field(default="rational", init=False)

    def __call__(self, f):
        return self.a / (np.asarray(f, dtype=np.float64) + self.b) ** 2 + self.c

    def to_dict(self):
        return {"kind": "rational", "a": self.a, "b": self.b, "c": self.c}


@dataclass(frozen=True)
class Piecewise:
    """``below(f)`` for ``f < breakpoint_mm``, ``above(f)`` from there on (paper eqs. 15-16)."""

    breakpoint_mm: float
    below: object
    above: object
    kind: str = field(default="piecewise", init=False)

    def __call__(self, f):
        f = np.asarray(f, dtype=np.float64)
        return np.where(f < self.breakpoint_mm, self.below(f), self.above(f))

    def to_dict(self):
        return {"kind": "piecewise", "breakpoint_mm": self.breakpoint_mm,
                "below": self.below.to_dict(), "above": self.above.to_dict()}


@dataclass(frozen=True)
class Spline:
    """A shape-preserving cubic through the samples (Fritsch-Carlson, as PCHIP), in ``x = 1/f`` or ``f``.

    Between two samples the curve stays between their values and turns only where the samples do,
    so a few samples cannot make it swing; beyond the samples it holds the nearest end (as
    :class:`Table`). Real zoom lenses are smooth in 1/f, the default variable.
    """

    focal_mm: tuple
    values: tuple
    variable: str = "1/f"
    kind: str = field(default="spline", init=False)

    @cached_property
    def _pieces(self):
        """Nodes, values, interval widths and PCHIP slopes in the spline's variable (once per curve:
        a law is evaluated every frame)."""
        x = np.asarray(self.focal_mm, np.float64)
        y = np.asarray(self.values, np.float64)
        if self.variable == "1/f":
            x, y = 1.0 / x[::-1], y[::-1]
        if len(x) == 1:
            return x, y, None, None
        h, d = np.diff(x), np.diff(y) / np.diff(x)
        m = np.empty(len(x))
        if len(x) == 2:
            m[:] = d[0]
        else:
            w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
            with np.errstate(divide="ignore", invalid="ignore"):
                inner = (w1 + w2) / (w1 / d[:-1] + w2 / d[1:])
            m[1:-1] = np.where(d[:-1] * d[1:] > 0, inner, 0.0)
            m[0], m[-1] = _end_slope(h[0], h[1], d[0], d[1]), _end_slope(h[-1], h[-2], d[-1], d[-2])
        return x, y, h, m

    def __call__(self, f):
        if np.ndim(f) == 0:       # one focal length (a frame's): plain floats, no array overhead
            x, y, h, m = self._scalar_pieces
            t = min(max(1.0 / float(f) if self.variable == "1/f" else float(f), x[0]), x[-1])
            if h is None:
                return y[0]
            i = min(max(bisect.bisect_right(x, t) - 1, 0), len(x) - 2)
        else:
            x, y, h, m = self._pieces
            f = np.asarray(f, dtype=np.float64)
            if h is None:
                return np.full(f.shape, y[0])
            t = np.clip(1.0 / f if self.variable == "1/f" else f, x[0], x[-1])
            i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)
        s = (t - x[i]) / h[i]
        return (y[i] * (1 + 2 * s) * (1 - s) ** 2 + y[i + 1] * s * s * (3 - 2 * s)
                + h[i] * s * (1 - s) * (m[i] * (1 - s) - m[i + 1] * s))

    @cached_property
    def _scalar_pieces(self):
        return tuple(None if a is None else a.tolist() for a in self._pieces)

    def to_dict(self):
        return {"kind": "spline", "focal_mm": list(self.focal_mm), "values": list(self.values),
                "variable": self.variable}


@dataclass(frozen=True)
class CorrectionSpline:
    """k1 or k2 from splines (:class:`Spline`) of the correction ``r_u - r_d`` at two radii.

    k1 and k2 trade off from one focal length to the next (a sample fitted with k2 and its neighbour
    without), so splines of each coefficient on its own can pair into a correction that neither
    neighbour has. The correction at two radii (px) is what the samples agree on: it is
    interpolated, and (k1, k2) solved from it, exactly reproducing every sample.
    """

    focal_mm: tuple
    radii_px: tuple
    corrections_px: tuple       # per radius, one value per sample
    coefficient: str = "k1"
    variable: str = "1/f"
    kind: str = field(default="correction_spline", init=False)

    @cached_property
    def _splines(self):
        return [Spline(self.focal_mm, tuple(c), self.variable) for c in self.corrections_px]

    def __call__(self, f):
        c0, c1 = (s(f) for s in self._splines)
        k1, k2 = coefficients_of((c0, c1), self.radii_px)
        return k1 if self.coefficient == "k1" else k2

    @classmethod
    def fit(cls, f, k1, k2, radii_px, variable="1/f"):
        """The (k1, k2) pair of curves through the samples."""
        c = corrections_of(k1, k2, radii_px).T
        data = (tuple(map(float, f)), tuple(map(float, radii_px)), tuple(tuple(map(float, row)) for row in c))
        return cls(*data, "k1", variable), cls(*data, "k2", variable)

    def to_dict(self):
        return {"kind": "correction_spline", "coefficient": self.coefficient, "focal_mm": list(self.focal_mm),
                "radii_px": list(self.radii_px), "corrections_px": [list(c) for c in self.corrections_px],
                "variable": self.variable}


#: Where a law's correction is described (pairs of k1 and k2 splines, the zoom-law prior): these
#: fractions of the frame's half-diagonal.
CORRECTION_RADII = (0.5, 1.0)


def half_diagonal(frame_size):
    """Distance (px) from the frame's centre to its corner pixel centres."""
    w, h = frame_size
    return math.hypot((w - 1) / 2, (h - 1) / 2)


def correction_radii(frame_size):
    """CORRECTION_RADII in px of ``frame_size``."""
    return tuple(c * half_diagonal(frame_size) for c in CORRECTION_RADII)


def corrections_of(k1, k2, radii_px):
    """The correction ``r_u - r_d`` (px) at each of two radii: shape (..., 2) for k1, k2 of shape (...)."""
    r = np.asarray(radii_px, np.float64)
    k1, k2 = np.asarray(k1, np.float64)[..., None], np.asarray(k2, np.float64)[..., None]
    return r / (1 + k1 * r * r + k2 * r ** 4) - r


def coefficients_of(corrections, radii_px):
    """(k1, k2) whose corrections at the two radii are ``corrections`` (px: a pair of numbers or arrays):
    ``1 + k1 r^2 + k2 r^4 = r / (r + d)`` at both."""
    (r0, r1), (c0, c1) = radii_px, corrections
    q0, q1 = r0 / (r0 + c0) - 1, r1 / (r1 + c1) - 1
    det = r0 ** 2 * r1 ** 4 - r1 ** 2 * r0 ** 4
    return (q0 * r1 ** 4 - q1 * r0 ** 4) / det, (r0 ** 2 * q1 - r1 ** 2 * q0) / det


def _end_slope(h0, h1, d0, d1):
    """PCHIP's one-sided slope at an end: a three-point estimate, kept from overshooting."""
    m = ((2 * h0 + h1) * d0 - h0 * d1) / (h0 + h1)
    if np.sign(m) != np.sign(d0):
        return 0.0
    if np.sign(d0) != np.sign(d1) and abs(m) > abs(3 * d0):
        return 3 * d0
    return m


#: The k2 curve of a one-parameter law.
ZERO = Polynomial((0.0,))


def _finite(where, name, value):
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{where}.{name} is {value!r}; expected a finite number")
    return v


def curve_from_dict(d, where="curve"):
    """Rebuild a curve from :meth:`to_dict`'s output, with clear errors (every number finite)."""
    if not isinstance(d, dict) or "kind" not in d:
        raise InputError(f"{where} must be an object with a 'kind', got {d!r:.80}")
    kind = d["kind"]
    try:
        if kind == "table":
            f = tuple(_finite(where, "focal_mm", v) for v in d["focal_mm"])
            v = tuple(_finite(where, "values", v) for v in d["values"])
            if len(f) != len(v) or len(f) < 1 or any(b <= a for a, b in zip(f, f[1:])):
                raise InputError(f"{where}: table needs equal-length focal_mm (increasing) and values")
            return Table(f, v)
        if kind == "spline":
            f = tuple(_finite(where, "focal_mm", v) for v in d["focal_mm"])
            v = tuple(_finite(where, "values", v) for v in d["values"])
            var = d.get("variable", "1/f")
            if len(f) != len(v) or len(f) < 1 or any(b <= a for a, b in zip(f, f[1:])) \
                    or var not in ("f", "1/f") or (var == "1/f" and f[0] <= 0):
                raise InputError(f"{where}: spline needs equal-length focal_mm (increasing, > 0 in 1/f) and "
                                 f"values, variable 'f' or '1/f'")
            return Spline(f, v, var)
        if kind == "correction_spline":
            f = tuple(_finite(where, "focal_mm", v) for v in d["focal_mm"])
            r = tuple(_finite(where, "radii_px", v) for v in d["radii_px"])
            c = tuple(tuple(_finite(where, "corrections_px", v) for v in row) for row in d["corrections_px"])
            var, coef = d.get("variable", "1/f"), d.get("coefficient")
            if len(r) != 2 or not 0 < r[0] < r[1] or len(c) != 2 or any(len(row) != len(f) for row in c) \
                    or len(f) < 1 or any(b <= a for a, b in zip(f, f[1:])) or coef not in ("k1", "k2") \
                    or var not in ("f", "1/f") or (var == "1/f" and f[0] <= 0):
                raise InputError(f"{where}: correction_spline needs focal_mm (increasing), two radii_px "
                                 f"(0 < r1 < r2), two rows of corrections_px, coefficient k1 or k2, variable "
                                 f"'f' or '1/f'")
            return CorrectionSpline(f, r, c, coef, var)
        if kind == "polynomial":
            var = d.get("variable", "f")
            if var not in ("f", "1/f"):
                raise InputError(f"{where}: polynomial variable must be 'f' or '1/f', got {var!r}")
            return Polynomial(tuple(_finite(where, "coeffs", c) for c in d["coeffs"]), var)
        if kind == "rational":
            return Rational(*(_finite(where, k, d[k]) for k in ("a", "b", "c")))
        if kind == "piecewise":
            return Piecewise(_finite(where, "breakpoint_mm", d["breakpoint_mm"]), curve_from_dict(d["below"], where + ".below"),
                             curve_from_dict(d["above"], where + ".above"))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{where}: malformed {kind} curve ({type(exc).__name__}: {exc})") from None
    raise InputError(f"{where}: unknown curve kind {kind!r}; expected table, spline, correction_spline, "
                     f"polynomial, rational or piecewise")


@dataclass
class ErrorBand:
    """How far a law's correction may be off along its range, px at ``frame_size``.

    ``x``: law-variable values (increasing); ``px``: the band there; ``variable``: what the band is
    interpolated in between them ("1/f" for focal lengths and sensor widths, "f" for zoom positions).
    Made by :class:`zoomcorr.calib.zoomprior.Uncertainty` from a prior learned on real zoom lenses;
    kept in the calibration file.
    """

    x: np.ndarray
    px: np.ndarray
    frame_size: tuple
    variable: str = "1/f"

    def at(self, x):
        """The band at the law variable ``x`` (linear in the band's variable between values; the ends held)."""
        xs = np.asarray(self.x, np.float64)
        if self.variable == "1/f":
            return float(np.interp(-1 / float(x), -1 / xs, self.px))
        return float(np.interp(float(x), xs, self.px))

    def worst(self):
        i = int(np.argmax(self.px))
        return float(self.x[i]), float(self.px[i])

    def to_dict(self):
        return {"x": [float(v) for v in self.x], "px": [round(float(v), 4) for v in self.px],
                "frame_size": [int(v) for v in self.frame_size], "variable": self.variable}

    @classmethod
    def from_dict(cls, d, where="band"):
        try:
            x, px = np.asarray(d["x"], np.float64), np.asarray(d["px"], np.float64)
            size = tuple(int(v) for v in d["frame_size"])
            var = d.get("variable", "1/f")
            if x.shape != px.shape or len(x) < 2 or np.any(np.diff(x) <= 0) or not np.all(np.isfinite(px)) \
                    or len(size) != 2 or var not in ("f", "1/f") or (var == "1/f" and x[0] <= 0):
                raise ValueError("x increasing (> 0 in 1/f), px finite, of one length, variable 'f' or '1/f'")
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where} must be {{x, px, frame_size, variable}}: {exc}") from None
        return cls(x, px, size, var)


@dataclass(frozen=True)
class ZoomLaw:
    """Distortion parameters of a zoom lens as functions of the focal length.

    Parameters
    ----------
    k1, xc, yc : callable
        Curves ``f_mm -> value`` (Table, Spline, Polynomial, Rational, Piecewise);
        k1 in px^-2, the centre in px.
    focal_range_mm : (float, float)
        The calibrated range; outside it :meth:`at` holds the nearest end.
    choices : dict, optional
        How each curve was chosen (set by the fit; informative only).
    k2 : callable, optional
        The second coefficient's curve (px^-4); zero everywhere by default
        (the one-parameter model).
    key : {"focal_mm", "hfov_deg", "zoom"}
        What the law is keyed by; the curves and ``focal_range_mm`` are in
        its variable (:func:`zoomcorr.host.zoomkey.to_law`): millimetres by
        default.
    """

    k1: object
    xc: object
    yc: object
    focal_range_mm: tuple
    choices: dict = field(default=None, compare=False)
    k2: object = ZERO
    key: str = "focal_mm"

    PARAMETERS = ("k1", "k2", "xc", "yc")

    def at(self, focal_mm, strict=False):
        """The :class:`DivisionModel` at ``focal_mm``, the law's variable (mm unless keyed otherwise).

        Outside the calibrated range the nearest end is used and a
        :class:`FocalRangeWarning` is issued; with ``strict=True`` an
        :class:`InputError` is raised instead.
        """
        f = self.snap(check_finite_number("focal length (mm)" if self.key == "focal_mm" else "zoom reading",
                                          focal_mm))
        lo, hi = self.focal_range_mm
        if not lo <= f <= hi:
            msg = f"{self.outside(f)}"
            if strict:
                raise InputError(msg)
            warnings.warn(msg + "; using the nearest end", FocalRangeWarning, stacklevel=2)
            f = min(max(f, lo), hi)
        return DivisionModel(float(self.k1(f)), float(self.xc(f)), float(self.yc(f)), float(self.k2(f)))

    def held(self, x):
        """:meth:`at` ``x``, the nearest end beyond the range without a warning (a caller that evaluates
        many points there, knowingly: a flight zoomed past the calibration, a band's grid)."""
        lo, hi = self.focal_range_mm
        return self.at(min(max(x, lo), hi))

    def snap(self, x):
        """``x``, or the range's end it is within rounding of (a reading converted from another key)."""
        for end in self.focal_range_mm:
            if abs(x - end) <= 1e-9 * max(abs(end), 1.0):
                return end
        return x

    def describe(self, x):
        """The law variable ``x`` as a reading of the law's key ("24 mm", "33.5 deg hfov", "zoom 0.4")."""
        return describe(self.key, from_law(self.key, x))

    def describe_range(self):
        return describe_range(self.key, *self.focal_range_mm)

    def outside(self, x):
        """The message for a reading outside the calibrated range."""
        what = "focal length" if self.key == "focal_mm" else "field of view" if self.key == "hfov_deg" \
            else "zoom position"
        return f"{what} {self.describe(x)} is outside the calibrated range {self.describe_range()}"

    def to_dict(self):
        d = {name: getattr(self, name).to_dict() for name in self.PARAMETERS}
        # a millimetre law keeps the file's old field; another key's range is in its law variable
        d["focal_range_mm" if self.key == "focal_mm" else "range"] = list(self.focal_range_mm)
        if self.choices:
            d["choices"] = dict(self.choices)
        return d

    @classmethod
    def from_dict(cls, d, where="law", key="focal_mm"):
        if not isinstance(d, dict):
            raise InputError(f"{where} must be an object, got {type(d).__name__}")
        check_key(key)
        field_name = "focal_range_mm" if key == "focal_mm" else "range"
        try:
            lo, hi = (float(v) for v in d[field_name])
        except (KeyError, TypeError, ValueError):
            unit = "in mm" if key == "focal_mm" else f"in the law variable of {key}"
            raise InputError(f"{where}.{field_name} must be [low, high] {unit}") from None
        positive = key != "zoom"
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi and (lo > 0 or not positive)):
            raise InputError(f"{where}.{field_name} must be {'0 < ' if positive else ''}low <= high "
                             f"(equal: one zoom setting), got [{lo}, {hi}]")
        curves = {}
        for name in cls.PARAMETERS:
            if name == "k2" and name not in d:   # a schema-1 file: the one-parameter model
                continue
            if name not in d:
                raise InputError(f"{where} misses the curve {name!r}")
            curves[name] = curve_from_dict(d[name], f"{where}.{name}")
        choices = d.get("choices")
        return cls(focal_range_mm=(lo, hi), choices=dict(choices) if isinstance(choices, dict) else None, key=key,
                   **curves)

    def check(self, width, height, where="law", n=9):
        """Refuse a law that is not finite, or leaves the model's domain, over its focal range.

        Evaluated at ``n`` focal lengths spread over the range (in 1/f, as
        the laws are smooth in it) and at both ends, on a ``width`` x
        ``height`` frame. Raises :class:`InputError` naming ``where``, the
        curve or focal length, and what was expected.
        """
        lo, hi = self.focal_range_mm
        spread = np.linspace(lo, hi, n) if lo <= 0 else 1.0 / np.linspace(1.0 / lo, 1.0 / hi, n)
        for f in sorted({lo, hi, *spread}):
            values = {}
            for name in self.PARAMETERS:
                try:
                    with np.errstate(all="ignore"):
                        values[name] = float(getattr(self, name)(f))
                except (ArithmeticError, ValueError) as exc:
                    raise InputError(f"{where}.{name} cannot be evaluated at {self.describe(f)} ({type(exc).__name__}: "
                                     f"{exc}); expected a finite curve over {self.describe_range()}") from None
                if not math.isfinite(values[name]):
                    raise InputError(f"{where}.{name} is {values[name]} at {self.describe(f)}; expected a finite "
                                     f"value over the calibrated range {self.describe_range()}")
            try:
                DivisionModel(**values).check_domain(width, height)
            except InputError as exc:
                raise InputError(f"{where} at {self.describe(f)}: {str(exc).splitlines()[0]}") from None
        return self


#: The paper's camera: 720x576 (PAL), 3-50 mm, the law of eqs. (15)-(17), with
#: eq. (17) as corrected in docs/paper-errata.md (x_c = m1 f + n1, y_c = m2 f + n2).
PAPER_FRAME_SIZE = (720, 576)
PAPER_LAW = ZoomLaw(
    k1=Piecewise(13.0,
                 Polynomial((-2.3516e-9, 6.7492e-8, -5.2085e-7)),  # eq. (15): p, q, r
                 Rational(-2.349e-5, 2.491, 5.949e-8)),              # eq. (16): a, b, c
    xc=Polynomial((0.8502, 332.6718)),                               # eq. (17): m1, n1
    yc=Polynomial((-1.3183, 323.0909)),                              # eq. (17): m2, n2
    focal_range_mm=(3.0, 50.0),
)
#: The focal lengths of the paper's calibration templates (section 3.2), mm.
PAPER_TEMPLATE_FOCALS_MM = (4.1, 5.6, 7.8, 13.2, 19.2, 29.0, 35.9, 43.0, 50.0)
