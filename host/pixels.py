"""Pixel types and frame shapes the corrector handles, and their checks."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

#: dtype -> (OpenCL type, is float, largest value)
PIXEL_TYPES = {
    np.dtype(np.uint8): ("uchar", False, 255),
    np.dtype(np.uint16): ("ushort", False, 65535),
    np.dtype(np.float32): ("float", True, None),
}
CHANNELS = (1, 3, 4)


def frame_layout(shape, dtype):
    """Check a frame shape and dtype; return ``(height, width, channels, dtype)``.

    Parameters
    ----------
    shape : tuple of int
        ``(H, W)`` for gray, ``(H, W, C)`` with C in 1, 3, 4 (BGR / BGRA).
    dtype : dtype-like
        uint8, uint16 or float32.
    """
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise InputError(f"dtype must be uint8, uint16 or float32, got {dtype!r}") from None
    shape = tuple(int(s) for s in shape)
    ok_shape = len(shape) == 2 or (len(shape) == 3 and shape[2] in CHANNELS)
    if dt not in PIXEL_TYPES or not ok_shape:
        raise InputError(
            f"frame must be uint8, uint16 or float32 of shape HxW or HxWx1/3/4, got {dt} {shape}")
    h, w = shape[:2]
    if h < 2 or w < 2:
        raise InputError(f"frame must be at least 2x2 pixels, got {dt} {shape}")
    return h, w, (shape[2] if len(shape) == 3 else 1), dt


def fill_values(fill, channels, dtype):
    """The border fill as ``channels`` float64 values, checked against ``dtype``'s range.

    ``fill`` is one number for every channel or one per channel.
    """
    dt = np.dtype(dtype)
    arr = np.asarray(fill, dtype=np.float64).ravel()
    if arr.size == 1:
        arr = np.repeat(arr, channels)
    if arr.size != channels or not np.all(np.isfinite(arr)):
        raise InputError(f"fill must be one finite number or {channels} (one per channel), got {fill!r}")
    _, is_float, vmax = PIXEL_TYPES[dt]
    if not is_float:
        if np.any(arr < 0) or np.any(arr > vmax):
            raise InputError(f"fill {fill!r} is outside the range of {dt} (0..{vmax})")
        arr = np.rint(arr)
    return arr


def describe(a):
    """``dtype shape`` of an array-like, for error messages."""
    dt = getattr(a, "dtype", type(a).__name__)
    return f"{dt} {tuple(getattr(a, 'shape', ()))}"


def check_finite_number(name, value):
    """``float(value)``, or :class:`InputError` naming ``name`` if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {v}")
    return v
