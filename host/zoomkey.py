"""Zoom keys: what a camera reports as it zooms, and the variable a zoom law takes for it.

A calibration's law may be keyed by

``focal_mm``
    the focal length in millimetres (lens metadata, DJI telemetry, a log);
    the law takes it as it is;
``hfov_deg``
    the horizontal field of view in degrees (MISB ST 0601 KLV, tag 16); the
    law takes the focal length in sensor widths, ``1 / (2 tan(hfov / 2))``,
    which is the focal length divided by the sensor's width: so a law keyed
    by field of view is the same function as one keyed by millimetres, up to
    the unit, and the same fitted forms (in f and 1/f) apply;
``zoom``
    a unitless zoom position (ONVIF's 0-1, VISCA's 0-0x4000); the law takes
    it as it is, and is fitted with forms in the position only (it may be 0).

Conversions between focal length and field of view need the sensor's width
(``f = w / (2 tan(hfov / 2))``); a zoom position converts to nothing.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

KEYS = ("focal_mm", "hfov_deg", "zoom")
#: The templates' tag of each key (TEMPLATE@24mm, TEMPLATE@hfov=33.5, TEMPLATE@zoom=0.42).
TAGS = {"focal_mm": "mm", "hfov_deg": "hfov", "zoom": "zoom"}


def check_key(key, what="zoom key"):
    if key not in KEYS:
        raise InputError(f"{what} must be one of {', '.join(KEYS)}, got {key!r}")
    return key


def check_value(key, value, what=None):
    """``value`` as a float, finite and in the key's domain; :class:`InputError` naming it otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or (key == "focal_mm" and v <= 0) or (key == "hfov_deg" and not 0 < v < 180):
        expected = {"focal_mm": "a focal length > 0 mm", "hfov_deg": "a field of view between 0 and 180 degrees",
                    "zoom": "a finite zoom position"}[key]
        raise InputError(f"{what or key} {value!r} is not {expected}")
    return v


def to_law(key, value):
    """The law's variable for a reading ``value`` of ``key``."""
    v = check_value(key, value)
    return 1.0 / (2.0 * math.tan(math.radians(v) / 2)) if key == "hfov_deg" else v


def from_law(key, x):
    """The reading of ``key`` whose law variable is ``x`` (the inverse of :func:`to_law`)."""
    return math.degrees(2.0 * math.atan(1.0 / (2.0 * x))) if key == "hfov_deg" else float(x)


def describe(key, value):
    """A reading as a person writes it: "24 mm", "33.5 deg hfov", "zoom 0.42"."""
    return {"focal_mm": f"{value:g} mm", "hfov_deg": f"{value:.4g} deg hfov", "zoom": f"zoom {value:g}"}[key]


def describe_span(key, a, b):
    """Readings ``a`` to ``b`` of ``key`` as a person writes them: "4.1-50 mm", "zoom 0-0.8"."""
    a, b = sorted((a, b))
    unit = {"focal_mm": " mm", "hfov_deg": " deg hfov", "zoom": ""}[key]
    return f"{'zoom ' if key == 'zoom' else ''}{a:.4g}-{b:.4g}{unit}"


def describe_range(key, x_lo, x_hi):
    """A range of the law's variable as readings of ``key``, low to high."""
    return describe_span(key, from_law(key, x_lo), from_law(key, x_hi))


def convert(value, src, dst, sensor_width_mm=None):
    """A reading of ``src`` as the law variable of a ``dst``-keyed law.

    Focal length and field of view convert into each other with the
    sensor's width; a zoom position converts to nothing.
    """
    check_key(src, "the reading's key")
    if src == dst:
        return to_law(dst, value)
    v = check_value(src, value)
    if "zoom" in (src, dst):
        raise InputError(f"a law keyed by {dst} cannot take a reading of {src} ({describe(src, v)}): "
                         f"a zoom position has no fixed relation to focal length or field of view")
    if sensor_width_mm is None:
        raise InputError(f"a law keyed by {dst} takes a reading of {src} ({describe(src, v)}) only with the "
                         f"sensor's width: give it (calibrate --sensor-width MM, or 'sensor_width_mm' "
                         f"in the calibration file)")
    if src == "focal_mm":                       # into a field-of-view law: focal length in sensor widths
        return v / sensor_width_mm
    return sensor_width_mm * to_law("hfov_deg", v)    # into a millimetre law


def spread(lo, hi, n):
    """``n`` values of a law's variable from ``lo`` to ``hi``: even in its log where it is positive (the
    distortion changes fastest at the wide end), else evenly (a zoom position from 0)."""
    return np.geomspace(lo, hi, n) if lo > 0 else np.linspace(lo, hi, n)


def check_sensor_width(value, where="sensor_width_mm"):
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and 0 < v < 1000):
        raise InputError(f"{where} {value!r} is not a sensor width in mm (expected a number between 0 and 1000)")
    return v
