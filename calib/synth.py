"""Synthetic distorted images with known parameters.

A distorted frame is rendered by the forward map (eq. 3): each distorted
pixel shows the undistorted source at ``model.undistort_points(pixel)``. The
source is either a pattern evaluated analytically at any undistorted point
(chessboards, line grids: no border effects) or a real image sampled
bilinearly (points outside it take the border's reflection).
"""

from __future__ import annotations

import numpy as np

from ..host.geometry import point_map, remap_maps
from ..host.model import DivisionModel


def chessboard(xu, yu, square=40.0, origin=(0.0, 0.0), angle_deg=0.0, contrast=(40, 215)):
    """A chessboard's value at undistorted points (float arrays), anti-aliasing left to the caller."""
    a = np.deg2rad(angle_deg)
    x, y = xu - origin[0], yu - origin[1]
    u = (np.cos(a) * x + np.sin(a) * y) / square
    v = (-np.sin(a) * x + np.cos(a) * y) / square
    on = (np.floor(u) + np.floor(v)) % 2 == 0
    return np.where(on, contrast[1], contrast[0]).astype(np.float32)


def render_distorted(pattern, model: DivisionModel, width, height, supersample=3, noise=0.0, seed=0):
    """Render ``pattern(xu, yu)`` as seen through the lens ``model``.

    Parameters
    ----------
    pattern : callable
        ``pattern(xu, yu) -> values`` on undistorted coordinates (px).
    model : DivisionModel
        The lens: distorted pixel p shows ``pattern(model.undistort_points(p))``.
    width, height : int
    supersample : int
        Sub-samples per pixel side (box filter), for anti-aliased edges.
    noise : float
        Standard deviation of added Gaussian noise, grey levels.

    Returns
    -------
    ndarray, uint8, shape (height, width)
    """
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    acc = np.zeros((height, width), np.float64)
    for oy in offs:
        for ox in offs:
            u = point_map(model, width, height, shift=(ox, oy))
            acc += pattern(u[..., 0], u[..., 1])
    img = acc / (s * s)
    if noise:
        img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def distort_image(source, model: DivisionModel, size=None, offset=(0.0, 0.0)):
    """Distort a real image: the frame sees ``source`` through the lens ``model``.

    Parameters
    ----------
    source : ndarray, HxW or HxWxC
        The undistorted scene. Undistorted point (x, y) of the frame is
        source pixel (x + offset[0], y + offset[1]).
    model : DivisionModel
    size : (int, int), optional
        Output (width, height); the source's by default.
    offset : (float, float)
        Where the frame's undistorted origin lies in the source, px.

    Returns
    -------
    ndarray, same dtype and channels as ``source``
    """
    import cv2

    w, h = size if size is not None else (source.shape[1], source.shape[0])
    mapx, mapy = remap_maps(point_map(model, w, h), offset)
    return cv2.remap(source, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
