"""Rendered flights: a real photo with lines, corrected, seen through a zoom lens as the zoom and the view move.

For the calibration check's tests and benchmark (``perf/check_bench.py``): the
scene is a real photo straightened with its own estimates; each frame shows a
part of it, magnified in proportion to the focal length and panned a little,
through the lens's division model at that focal length. The frames are
rendered at the lens's true model, so any calibration can be checked against
them: the truth is known at every frame.
"""

from __future__ import annotations

import math

import numpy as np

from ..host.geometry import point_map, remap_maps


#: A straightened scene is accepted where the estimate of it differs from no distortion by at most this (px
#: at the photo's size) ...
STRAIGHT_PX = 0.2
#: ... after at most this many estimates of the scene so far (each composed into one map of the photo).
STRAIGHTEN_ROUNDS = 4


def straightened_scene(photo, estimate):
    """The photo straightened by its own estimates until the estimate of the result finds it straight.

    ``estimate(image)``: zoomcorr's estimate (an Estimate). One estimate of a strongly distorted photo
    leaves a pixel or two of distortion; the scene is estimated again and the correction composed, up to
    STRAIGHTEN_ROUNDS times, each from the photo itself (one resampling). Returns ``(scene, history)``:
    the scene, or None where the estimate is not confident or the scene is not found straight to
    STRAIGHT_PX (its lines are then not straight enough to judge a check by); ``history`` the
    distortion (px) each estimate found.
    """
    import cv2

    from ..calib.metrics import model_difference
    from ..host.model import DivisionModel

    h, w = photo.shape[:2]
    none = DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2)
    maps, image, history = None, photo, []
    for _ in range(STRAIGHTEN_ROUNDS + 1):
        est = estimate(image)
        if not est.confident:
            return None, history
        history.append(model_difference(est.model, none, w, h))
        if maps is not None and history[-1] <= STRAIGHT_PX:
            return image, history
        step = np.stack(remap_maps(point_map(est.model, w, h, to="distorted")), axis=-1)
        maps = step if maps is None else np.stack(
            [cv2.remap(maps[..., j], step[..., 0], step[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
             for j in range(2)], axis=-1)
        image = cv2.remap(photo, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    return None, history


def sweep(lo, hi, n):
    """``n`` focal lengths from ``lo`` to ``hi`` and back, even in log f (a zoom's usual travel)."""
    t = np.linspace(0.0, 2.0, n, endpoint=False)
    u = np.where(t < 1, t, 2 - t)
    return lo * (hi / lo) ** u


def wide_scale(scene, wide, size):
    """Scene px per frame px at the widest zoom (lens model ``wide``): its undistorted field fills most
    of the scene."""
    w, h = size
    u = point_map(wide, w, h)
    half = np.max(np.abs(u - [(w - 1) / 2, (h - 1) / 2]), axis=(0, 1))     # the undistorted half-extent
    return 0.92 * min((scene.shape[1] - 1) / 2 / half[0], (scene.shape[0] - 1) / 2 / half[1])


def render_flight(scene, models, focals, size, seed=0, noise=1.0):
    """Frames of ``size`` (w, h): frame i sees ``scene`` through ``models[i]`` at focal ``focals[i]``.

    The widest frame's undistorted field fills most of the scene; longer focal
    lengths magnify it in proportion, the view panning slowly within what the
    scene holds at that zoom.
    """
    import cv2

    w, h = size
    sh, sw = scene.shape[:2]
    rng = np.random.default_rng(seed)
    fmin = float(np.min(focals))
    s0 = wide_scale(scene, models[int(np.argmin(focals))], size)
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    frames = []
    for i, (model, f) in enumerate(zip(models, focals)):
        s = s0 * fmin / f
        ui = point_map(model, w, h)
        ext = np.max(np.abs(ui - c), axis=(0, 1)) * s
        room = np.maximum(np.array([(sw - 1) / 2, (sh - 1) / 2]) - ext, 0)
        phase = 2 * math.pi * i / max(len(focals), 1) + seed
        centre = np.array([(sw - 1) / 2, (sh - 1) / 2]) + room * 0.8 * np.array([math.sin(phase), math.cos(1.3 * phase)])
        q = (ui - c) * s + centre
        img = cv2.remap(scene, q[..., 0].astype(np.float32), q[..., 1].astype(np.float32), cv2.INTER_AREA
                        if s > 1.5 else cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        if noise:
            img = np.clip(img.astype(np.float32) + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        frames.append(img)
    return frames


def line_scene(seed=0, size=(2144, 1424), n=140):
    """Straight segments of many directions, widths and greys on a mid-grey ground."""
    import cv2

    rng = np.random.default_rng(seed)
    w, h = size
    img = np.full((h, w, 3), 120, np.uint8)
    for _ in range(n):
        x0, y0, a, length = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0, np.pi), rng.uniform(300, 1800)
        p = (int(x0 - np.cos(a) * length / 2), int(y0 - np.sin(a) * length / 2))
        q = (int(x0 + np.cos(a) * length / 2), int(y0 + np.sin(a) * length / 2))
        cv2.line(img, p, q, tuple(int(v) for v in rng.integers(0, 255, 3)), int(rng.integers(3, 11)), cv2.LINE_AA)
    return img
