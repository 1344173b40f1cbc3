"""Output geometry: which undistorted point each output pixel shows.

An output pixel ``(X, Y)`` shows the undistorted point
``(x0 + sx * X, y0 + sy * Y)``. Three fits are built in:

``same``
    The output has the input's size and output pixel ``(x, y)`` shows the
    undistorted point ``(x, y)``.
``full``
    A canvas that holds every source pixel; its bounds come from the whole
    corrected border (for pincushion the extremes are at the edge midpoints,
    not the corners, so the four corners alone are not enough).
``crop``
    The largest axis-aligned rectangle with no invalid pixel, scaled to the
    output size (as OpenCV's ``alpha = 0``).

A geometry built from several models (the models a zoom law gives over its
focal range, say) can be pinned for a whole sequence: ``full`` takes the
union of the canvases and ``crop`` the intersection of the rectangles, so the
frame size stays constant while the zoom changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .model import DivisionModel

#: A full canvas larger than this many times the input area is refused.
MAX_FULL_AREA_RATIO = 16


def _models(models):
    if isinstance(models, DivisionModel):
        return [models]
    models = list(models)
    if not models or not all(isinstance(m, DivisionModel) for m in models):
        raise InputError("expected a DivisionModel or a non-empty sequence of them")
    return models


def border_points(width, height):
    """Every pixel centre on the frame's border, shape (2 (W + H) - 4, 2), (x, y)."""
    xs = np.arange(width, dtype=np.float64)
    ys = np.arange(1, height - 1, dtype=np.float64)
    top = np.column_stack([xs, np.zeros_like(xs)])
    bottom = np.column_stack([xs, np.full_like(xs, height - 1)])
    left = np.column_stack([np.zeros_like(ys), ys])
    right = np.column_stack([np.full_like(ys, width - 1), ys])
    return np.concatenate([top, bottom, left, right])


def pixel_grid(width, height, shift=(0.0, 0.0)):
    """Every pixel (x, y) of a ``width`` x ``height`` frame, plus ``shift``: an (H, W, 2) float64 array."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([xs + shift[0], ys + shift[1]], axis=-1)


def point_map(model, width, height, to="undistorted", shift=(0.0, 0.0)):
    """Where ``model`` sends every pixel of a ``width`` x ``height`` frame: an (H, W, 2) float64 array.

    The one "pixel grid -> coordinates through a model" of zoomcorr (the
    OpenCV maps, the synthetic renderings, the demo, the benchmarks).

    Parameters
    ----------
    model : DivisionModel
    width, height : int
    to : {"undistorted", "distorted"}
        "undistorted": each pixel taken as a distorted point, its undistorted
        point (what a lens shows there: rendering). "distorted": each pixel
        taken as an undistorted point, its source in the distorted frame (a
        correction's map), NaN where it has none.
    shift : (float, float)
        Added to every pixel first (sub-pixel samples).
    """
    grid = pixel_grid(width, height, shift).reshape(-1, 2)
    if to == "undistorted":
        out = model.undistort_points(grid)
    elif to == "distorted":
        out = model.distort_points(grid, invalid="nan")
    else:
        raise InputError(f"to must be 'undistorted' or 'distorted', got {to!r}")
    return out.reshape(height, width, 2)


def remap_maps(points, offset=(0.0, 0.0), invalid=-1.0):
    """``cv2.remap`` maps (mapx, mapy, float32) of an (H, W, 2) point map, plus ``offset``.

    Points that are not finite become ``invalid`` (-1: outside any frame;
    None keeps them as they are).
    """
    pts = points if invalid is None else np.where(np.isfinite(points), points, invalid)
    return ((pts[..., 0] + offset[0]).astype(np.float32), (pts[..., 1] + offset[1]).astype(np.float32))


def _check_size(size, what="size"):
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be (width, height), got {size!r}") from None
    if w < 2 or h < 2:
        raise InputError(f"{what} must be at least 2x2 pixels, got {w}x{h}")
    return w, h


@dataclass(frozen=True)
class Geometry:
    """An output frame: its size and the undistorted point each pixel shows.

    Parameters
    ----------
    width, height : int
        Output size in pixels.
    x0, y0 : float
        Undistorted point (px) shown by output pixel (0, 0).
    sx, sy : float
        Undistorted pixels per output pixel along x and y.
    """

    width: int
    height: int
    x0: float = 0.0
    y0: float = 0.0
    sx: float = 1.0
    sy: float = 1.0

    def __post_init__(self):
        if int(self.width) < 1 or int(self.height) < 1:
            raise InputError(f"output size must be positive, got {self.width}x{self.height}")
        for name in ("x0", "y0", "sx", "sy"):
            if not math.isfinite(float(getattr(self, name))):
                raise InputError(f"geometry {name} must be finite, got {getattr(self, name)}")
        if not (self.sx > 0 and self.sy > 0):
            raise InputError(f"geometry scales must be positive, got sx={self.sx}, sy={self.sy}")

    @property
    def shape(self):
        """Output ``(height, width)``."""
        return (int(self.height), int(self.width))

    def chroma(self):
        """This geometry for the half-size chroma planes of 4:2:0 frames, in half-size pixels.

        A chroma sample (i + 0.5) / 2 below luma sample i: an output chroma
        sample shows the luma geometry's point there, halved.
        """
        return Geometry(self.width // 2, self.height // 2, self.x0 / 2 + 0.25 * (self.sx - 1),
                        self.y0 / 2 + 0.25 * (self.sy - 1), self.sx, self.sy)

    # -- constructors --------------------------------------------------------
    @classmethod
    def same(cls, width, height):
        """The input's size; output pixel (x, y) shows undistorted point (x, y)."""
        return cls(int(width), int(height))

    @classmethod
    def full(cls, models, width, height, size=None):
        """A canvas holding every source pixel of a ``width x height`` frame.

        Parameters
        ----------
        models : DivisionModel or sequence of DivisionModel
            With several, the canvas holds every source pixel under each.
        width, height : int
            Input frame size.
        size : (int, int), optional
            Output (width, height). By default the canvas keeps the scale of
            the distortion centre (1 output pixel per undistorted pixel) and
            its size follows from the bounds.
        """
        left = top = math.inf
        right = bottom = -math.inf
        border = border_points(width, height)
        for m in _models(models):
            m.check_domain(width, height)
            u = m.undistort_points(border)
            left, top = min(left, u[:, 0].min()), min(top, u[:, 1].min())
            right, bottom = max(right, u[:, 0].max()), max(bottom, u[:, 1].max())
        if size is not None:
            w, h = _check_size(size)
            return cls(w, h, left, top, (right - left) / (w - 1), (bottom - top) / (h - 1))
        x0, y0 = math.floor(left), math.floor(top)
        w, h = math.ceil(right) - x0 + 1, math.ceil(bottom) - y0 + 1
        if w * h > MAX_FULL_AREA_RATIO * width * height:
            raise InputError(
                f"the full canvas would be {w}x{h} pixels, over {MAX_FULL_AREA_RATIO}x the "
                f"{width}x{height} input; give an output size (size=(w, h); --size WxH on the command line) "
                "or use fit='crop'")
        return cls(w, h, float(x0), float(y0))

    @classmethod
    def crop(cls, models, width, height, size=None):
        """The largest valid axis-aligned rectangle, scaled to ``size``.

        Parameters
        ----------
        models : DivisionModel or sequence of DivisionModel
            With several, the rectangle is valid under each.
        width, height : int
            Input frame size.
        size : (int, int), optional
            Output (width, height); the input's by default.
        """
        models = _models(models)
        w, h = _check_size(size if size is not None else (width, height))
        left = top = -math.inf
        right = bottom = math.inf
        ys = np.arange(height, dtype=np.float64)
        xs = np.arange(width, dtype=np.float64)
        for m in models:
            m.check_domain(width, height)
            lft = m.undistort_points(np.column_stack([np.zeros_like(ys), ys]))
            rgt = m.undistort_points(np.column_stack([np.full_like(ys, width - 1), ys]))
            tp = m.undistort_points(np.column_stack([xs, np.zeros_like(xs)]))
            bt = m.undistort_points(np.column_stack([xs, np.full_like(xs, height - 1)]))
            left, right = max(left, lft[:, 0].max()), min(right, rgt[:, 0].min())
            top, bottom = max(top, tp[:, 1].max()), min(bottom, bt[:, 1].min())
        # The rectangle through the innermost border points is valid for a
        # centred radial map, but not always for an off-centre one: shrink it
        # about its centre until its whole border has a source in the frame.
        cx, cy = (left + right) / 2, (top + bottom) / 2
        hw, hh = (right - left) / 2, (bottom - top) / 2
        for _ in range(200):
            g = cls(w, h, cx - hw, cy - hh, 2 * hw / (w - 1), 2 * hh / (h - 1))
            if all(_border_has_source(g, m, width, height) for m in models):
                return g
            hw *= 0.995
            hh *= 0.995
        raise InputError("no valid crop rectangle found for these distortion parameters")


def _border_has_source(geometry, model, width, height, eps=1e-6):
    """True if every output border pixel of ``geometry`` maps inside the input frame."""
    gw, gh = geometry.width, geometry.height
    pts = border_points(gw, gh) * [geometry.sx, geometry.sy] + [geometry.x0, geometry.y0]
    d = model.distort_points(pts, invalid="nan")
    return bool(np.all((d[:, 0] >= -eps) & (d[:, 0] <= width - 1 + eps)
                       & (d[:, 1] >= -eps) & (d[:, 1] <= height - 1 + eps)))


def resolve_geometry(fit, models, width, height):
    """A :class:`Geometry` from a fit name or a pinned geometry.

    Parameters
    ----------
    fit : {"same", "full", "crop"} or Geometry
        A name computes the geometry from ``models``; a Geometry is returned as is.
    models : DivisionModel or sequence of DivisionModel
    width, height : int
        Input frame size.
    """
    if isinstance(fit, Geometry):
        return fit
    if fit == "same":
        return Geometry.same(width, height)
    if fit == "full":
        return Geometry.full(models, width, height)
    if fit == "crop":
        return Geometry.crop(models, width, height)
    raise InputError(f"fit must be 'same', 'full', 'crop' or a Geometry, got {fit!r}")
