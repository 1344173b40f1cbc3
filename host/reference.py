"""The NumPy twin of ``kernels/undistort.cl``: the same computation, plainly.

It is the specification of the kernel (when the two disagree, this is read
first) and the reference the tests compare the kernel against. It mirrors the
kernel step by step, including its compute type (float32 by default): float
bilinear weights from the exact source position; integer pixels rounded to
nearest (ties to even) and saturated; neighbours outside the frame take the
fill value. The CPU-tuned kernel blends uint8 pixels on x86 in 16-bit fixed
point (the weights rounded to 2^-14): within 1/32 of a grey level of this
blend before rounding, so at most one grey level from it after, and that only
where the blend lies so close to a half
(``test_fixed_point_blend_rounds_as_the_twin`` bounds the share).
"""

from __future__ import annotations

import numpy as np

from .geometry import Geometry
from .model import NODE_STEP, NODE_TOLERANCE, DivisionModel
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
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        f, df = _residual(model, t0, ru2, dtype)
        t = t0 - f / df
    return np.where(has, t, t_(-2))


def _residual(model, t, ru2, dtype):
    """``F(t) = t - a (1+t)^2 - b (1+t)^4`` and ``F'(t)`` (``a = k1 r_u^2``, ``b = k2 r_u^4``), the
    map's equation in displacement form: ``ZC_F`` and ``ZC_DF`` of ``kernels/division.h``."""
    t_ = np.dtype(dtype).type
    one = t_(1)
    a = t_(model.k1) * ru2
    b = t_(model.k2) * ru2 * ru2
    s = one + t
    s2 = s * s
    return t - a * s2 - b * (s2 * s2), one - t_(2) * a * s - t_(4) * b * (s2 * s)


def _positions_x(geometry, X, dtype):
    t_ = np.dtype(dtype).type
    return t_(geometry.x0) + t_(geometry.sx) * X.astype(dtype)


def node_displacement(model: DivisionModel, geometry: Geometry, dx, dy2, table, dtype=np.float32):
    """The displacement of every output pixel as the CPU-tuned kernel computes it.

    Exactly at every ``NODE_STEP``-th column (the nodes); between them, by the quadratic through
    the three nodes of each group of two intervals (16 columns from a multiple of 16) where the
    interval passes the test at its middle, else exactly. The test: there the quadratic's ``t``
    leaves the residual ``F(t) = t - a (1+t)^2 - b (1+t)^4`` (``a = k1 r_u^2``, ``b = k2 r_u^4``),
    and ``F / F'`` is, to first order, how far ``t`` is off; the interval passes where
    ``F^2 r_u^2 <= NODE_TOLERANCE^2 F'^2`` and ``F' > 0``. ``dx``: the pixels' ``x_u - x_c``
    (H_out, W_out); ``dy2``: each row's ``(y_u - y_c)^2`` (H_out, 1). See ``kernels/undistort.cl``.
    """
    t_ = np.dtype(dtype).type
    step = NODE_STEP
    w = geometry.width
    groups = -(-w // (2 * step))
    Xn = np.arange(2 * groups + 1) * step
    dxn = _positions_x(geometry, Xn, dtype)[None, :] - t_(model.xc)
    tn = displacement(model, dxn * dxn + dy2, table, dtype)
    tn = np.where(tn < -1, t_(np.nan), tn)
    with np.errstate(invalid="ignore", over="ignore"):
        t0, t1, t2 = tn[:, 0:-1:2], tn[:, 1::2], tn[:, 2::2]        # per group
        d1 = (t1 - t0) * t_(1 / step)
        d2 = ((t2 - t1) * t_(1 / step) - d1) * t_(1 / (2 * step))

        def quadratic(g, j):
            return t0[:, g] + j * (d1[:, g] + (j - t_(step)) * d2[:, g])

        p = np.arange(2 * groups)                                    # intervals
        t = quadratic(p // 2, np.where(p % 2, 3 * step // 2, step // 2).astype(dtype))
        dm = _positions_x(geometry, p * step + step // 2, dtype)[None, :] - t_(model.xc)
        mid_ru2 = dm * dm + dy2
        f, df = _residual(model, t, mid_ru2, dtype)
        passes = (df > 0) & (f * f * mid_ru2 <= np.float32(NODE_TOLERANCE) ** 2 * (df * df))
        X = np.arange(w)
        t = quadratic(X // (2 * step), (X % (2 * step)).astype(dtype))
    use = passes[:, X // step]
    if use.all():
        return t
    exact = displacement(model, dx * dx + dy2, table, dtype)
    return np.where(use, t, exact)


def source_positions(model: DivisionModel, geometry: Geometry, width, height, dtype=np.float32,
                     nodes=False):
    """Distorted source position of every output pixel, as the kernel computes it.

    ``nodes``: as the CPU-tuned kernel (``undistort.cl``), which interpolates a frame's map
    between nodes where ``k2 != 0`` (:func:`node_displacement`); else exactly at every pixel,
    as ``undistort_portable.cl`` and the Vulkan kernel.

    Returns
    -------
    xd, yd : ndarray, shape (H_out, W_out), ``dtype``
        Source (x, y) in pixels.
    valid : ndarray of bool, shape (H_out, W_out)
        False where the pixel has no source or all four neighbours lie
        outside the ``width x height`` input.
    """
    t_ = np.dtype(dtype).type
    X = np.arange(geometry.width)[None, :]
    Y = np.arange(geometry.height, dtype=dtype)[:, None]
    xu = _positions_x(geometry, X, dtype)
    yu = t_(geometry.y0) + t_(geometry.sy) * Y
    dx, dy = xu - t_(model.xc), yu - t_(model.yc)
    table = model.radial_table(width, height) if model.k2 != 0 else None
    if nodes and model.k2 != 0:
        t = node_displacement(model, geometry, dx, dy * dy, table, dtype)
    else:
        t = displacement(model, dx * dx + dy * dy, table, dtype)
    xd, yd = xu + t * dx, yu + t * dy
    with np.errstate(invalid="ignore"):
        valid = (t > -1) & (xd > -1) & (yd > -1) & (xd < width) & (yd < height)
    return xd, yd, valid


def undistort_reference(frame, model: DivisionModel, geometry: Geometry | None = None,
                        fill=0, compute_dtype=np.float32, nodes=False):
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
    nodes : bool
        The inverse map as the CPU-tuned kernel computes it: where ``k2 != 0``, exact at nodes
        and by quadratics between (:func:`node_displacement`); False: exact at every pixel.

    Returns
    -------
    ndarray, shape (H_out, W_out[, C]), the frame's dtype
    """
    h, w = frame.shape[:2]
    geometry = geometry or Geometry.same(w, h)
    src = frame.reshape(h, w, -1).astype(np.float32)
    fill = fill_values(fill, src.shape[2], frame.dtype).astype(np.float32)

    xd, yd, valid = source_positions(model, geometry, w, h, compute_dtype, nodes)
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
