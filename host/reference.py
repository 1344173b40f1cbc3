"""The NumPy twin of ``kernels/undistort.cl``: the same computation, plainly.

It is the specification of the kernel (when the two disagree, this is read
first) and the reference the tests compare the kernel against. It mirrors the
kernel step by step, including its compute type (float32 by default): float
bilinear weights from the exact source position; integer pixels rounded to
nearest (ties to even) and saturated; neighbours outside the frame take the
fill value.
"""

from __future__ import annotations

import numpy as np

from .geometry import Geometry
from .model import DivisionModel
from .pixels import PIXEL_TYPES, fill_values


def displacement(model: DivisionModel, ru2, table=None, dtype=np.float32):
    """The inverse map's displacement ``t`` (``r_d = r_u (1 + t)``), as the kernels compute it.

    ``inverse_displacement()`` of ``kernels/division.h``: with ``k2 = 0`` the
    closed-form root; otherwise the radial table read linearly and one Newton
    step. ``t = -2`` where the point has no source.

    Parameters
    ----------
    model : DivisionModel
    ru2 : ndarray of ``dtype``
        Squared undistorted radii (px^2).
    table : (ndarray, float), optional
        ``model.radial_table(...)``; needed when ``k2 != 0``.
    """
    t_ = np.dtype(dtype).type
    one = t_(1)
    if model.k2 == 0:
        q = t_(4) * t_(model.k1) * ru2
        disc = one - q
        root = one + np.sqrt(np.maximum(disc, t_(0)))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(disc >= 0, q / (root * root), t_(-2))
    radial, scale = table
    radial = radial.astype(dtype)
    pos = ru2 * t_(scale)
    has = pos <= t_(len(radial) - 1)
    i = np.minimum(np.where(has, pos, t_(0)).astype(np.int32), len(radial) - 2)
    fr = pos - i.astype(dtype)
    t0 = radial[i] + fr * (radial[i + 1] - radial[i])
    a = t_(model.k1) * ru2
    b = t_(model.k2) * ru2 * ru2
    s = one + t0
    s2 = s * s
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        t = t0 - (t0 - a * s2 - b * (s2 * s2)) / (one - t_(2) * a * s - t_(4) * b * (s2 * s))
    return np.where(has, t, t_(-2))


def source_positions(model: DivisionModel, geometry: Geometry, width, height, dtype=np.float32):
    """Distorted source position of every output pixel, as the kernel computes it.

    Returns
    -------
    xd, yd : ndarray, shape (H_out, W_out), ``dtype``
        Source (x, y) in pixels.
    valid : ndarray of bool, shape (H_out, W_out)
        False where the pixel has no source or all four neighbours lie
        outside the ``width x height`` input.
    """
    t_ = np.dtype(dtype).type
    X = np.arange(geometry.width, dtype=dtype)[None, :]
    Y = np.arange(geometry.height, dtype=dtype)[:, None]
    xu = t_(geometry.x0) + t_(geometry.sx) * X
    yu = t_(geometry.y0) + t_(geometry.sy) * Y
    dx, dy = xu - t_(model.xc), yu - t_(model.yc)
    table = model.radial_table(width, height) if model.k2 != 0 else None
    t = displacement(model, dx * dx + dy * dy, table, dtype)
    xd, yd = xu + t * dx, yu + t * dy
    valid = (t > -1) & (xd > -1) & (yd > -1) & (xd < width) & (yd < height)
    return xd, yd, valid


def undistort_reference(frame, model: DivisionModel, geometry: Geometry | None = None,
                        fill=0, compute_dtype=np.float32):
    """Undistort one frame with NumPy, as the kernel does.

    Parameters
    ----------
    frame : ndarray, shape (H, W) or (H, W, C), uint8, uint16 or float32
        The distorted frame (C = 3 or 4, channels in OpenCV's order).
    model : DivisionModel
    geometry : Geometry, optional
        Output geometry; ``Geometry.same(W, H)`` by default.
    fill : float or sequence of float
        Value of output pixels with no source, per channel or for all.
    compute_dtype : dtype
        Type of the coordinate maths; float32 is the kernel's.

    Returns
    -------
    ndarray, shape (H_out, W_out[, C]), the frame's dtype
    """
    h, w = frame.shape[:2]
    geometry = geometry or Geometry.same(w, h)
    src = frame.reshape(h, w, -1).astype(np.float32)
    fill = fill_values(fill, src.shape[2], frame.dtype).astype(np.float32)

    xd, yd, valid = source_positions(model, geometry, w, h, compute_dtype)
    xd, yd = np.where(valid, xd, 0), np.where(valid, yd, 0)
    fx, fy = np.floor(xd), np.floor(yd)
    ix, iy = fx.astype(np.int64), fy.astype(np.int64)
    ax, ay = (xd - fx).astype(np.float32), (yd - fy).astype(np.float32)
    one = np.float32(1)
    weights = [(one - ax) * (one - ay), ax * (one - ay), (one - ax) * ay, ax * ay]

    acc = np.zeros(xd.shape + (src.shape[2],), dtype=np.float32)
    for (ox, oy), wgt in zip([(0, 0), (1, 0), (0, 1), (1, 1)], weights):
        nx, ny = ix + ox, iy + oy
        inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
        v = np.where(inside[..., None], src[np.clip(ny, 0, h - 1), np.clip(nx, 0, w - 1)], fill)
        acc += wgt[..., None] * v
    out = np.where(valid[..., None], acc, fill)
    _, is_float, vmax = PIXEL_TYPES[frame.dtype]
    if not is_float:
        out = np.clip(np.rint(out), 0, vmax)  # convert_<T>_sat_rte
    out = out.astype(frame.dtype)
    return out.reshape(out.shape[:2] + frame.shape[2:])
