"""Correcting video: a focal length per frame, the zoom law, one corrector plan.

The focal log is a CSV with a header naming its two columns: ``frame`` (or
``time_s``) and ``focal_mm``. Focal lengths between entries are interpolated
linearly; before the first and after the last entry the nearest is held.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from .corrector import Corrector
from .errors import InputError
from .geometry import Geometry
from .imageio import atomic_output

VIDEO_SUFFIXES = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "mp4v", ".mov": "mp4v"}


def read_focal_log(path):
    """Read a focal log: returns ``(key, values, focal_mm)``, key "frame" or "time_s".

    Rows must be numeric, keys strictly increasing, focal lengths finite and
    positive; a bad row raises :class:`InputError` naming its line.
    """
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        raise InputError(f"cannot read focal log {str(p)!r}: {exc.strerror or exc}") from None
    rows = list(csv.reader(lines))
    if not rows:
        raise InputError(f"focal log {str(p)!r} is empty")
    header = [h.strip().lower() for h in rows[0]]
    key = "frame" if "frame" in header else "time_s" if "time_s" in header else None
    if key is None or "focal_mm" not in header:
        raise InputError(f"focal log {str(p)!r} needs a header with 'frame' or 'time_s', and 'focal_mm'; got {rows[0]}")
    ki, fi = header.index(key), header.index("focal_mm")
    keys, focals = [], []
    for n, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            k, f = float(row[ki]), float(row[fi])
        except (IndexError, ValueError):
            raise InputError(f"focal log {p.name} line {n}: expected numbers in {key!r} and 'focal_mm', got {row}") from None
        if not (math.isfinite(k) and math.isfinite(f) and f > 0):
            raise InputError(f"focal log {p.name} line {n}: need finite values and focal_mm > 0, got {row}")
        if keys and k <= keys[-1]:
            raise InputError(f"focal log {p.name} line {n}: {key} {k:g} does not increase (previous {keys[-1]:g})")
        keys.append(k)
        focals.append(f)
    if not keys:
        raise InputError(f"focal log {str(p)!r} has no rows")
    return key, np.array(keys), np.array(focals)


def focal_per_frame(log, n_frames, fps):
    """Focal length (mm) of frames 0..n_frames-1 from a focal log (see :func:`read_focal_log`)."""
    key, keys, focals = log
    t = np.arange(n_frames, dtype=np.float64)
    if key == "time_s":
        t = t / fps
    return np.interp(t, keys, focals)


def correct_stream(frames, focals, calibration, fit="same", fill=0):
    """Correct an iterable of frames, one focal length each (the Python API of ``correct VIDEO``).

    Parameters
    ----------
    frames : iterable of ndarray
        All of the calibration's frame size, one dtype and channel count.
    focals : iterable of float
        Focal length (mm) of each frame.
    calibration : Calibration
    fit : {"same", "full", "crop"} or Geometry
        With "full" or "crop", one geometry for the whole sequence, covering
        (or valid for) the law over the calibrated focal range.

    Yields
    ------
    ndarray
        The corrected frames, all of one size.
    """
    corr = None
    w, h = calibration.frame_size
    for frame, f in zip(frames, focals):
        if corr is None:
            if frame.shape[1] != w or frame.shape[0] != h:
                raise InputError(f"video frames are {frame.shape[1]}x{frame.shape[0]}, "
                                 f"the calibration is for {w}x{h}")
            geom = fit
            if fit in ("full", "crop"):
                lo, hi = calibration.law.focal_range_mm
                models = [calibration.law.at(x) for x in np.geomspace(lo, hi, 48)]
                geom = Geometry.full(models, w, h) if fit == "full" else Geometry.crop(models, w, h)
            corr = Corrector(frame.shape, frame.dtype, fit=geom, fill=fill)
        yield corr(np.ascontiguousarray(frame), calibration.at(f))


def correct_video(src, dst, calibration, focal=None, focal_log=None, fit="same", progress=True,
                  log=sys.stderr):
    """Correct a video file; every input frame gets an output frame.

    The output is written to a temporary file beside ``dst`` and renamed when
    complete: an interruption leaves no partial file under ``dst``.

    Returns
    -------
    dict
        frames, seconds, frames_per_s (of the whole loop, decoding and
        encoding included), focal range used.
    """
    import cv2

    src, dst = Path(src), Path(dst)
    if (focal is None) == (focal_log is None):
        raise InputError("give exactly one of a fixed focal length and a focal log")
    if dst.suffix.lower() not in VIDEO_SUFFIXES:
        raise InputError(f"output {str(dst)!r} must end in one of {', '.join(VIDEO_SUFFIXES)}")
    if src.resolve() == dst.resolve():
        raise InputError(f"output {str(dst)!r} is the input; choose another name")
    if not dst.parent.resolve().is_dir():
        raise InputError(f"output folder {str(dst.parent)!r} does not exist")
    if not src.is_file():
        raise InputError(f"video {str(src)!r} does not exist or is not a file")
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        raise InputError(f"video {str(src)!r} could not be opened (unreadable or not a video)")
    repeated = []
    try:
        fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
        n_hint = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        frames, misses = [], 0
        # A frame that does not decode, before the container's frame count is
        # reached, is replaced by the previous one (and reported), so that
        # every input frame has an output frame; 25 bad frames in a row end it.
        while True:
            ok, frame = cap.read()
            if ok:
                frames.append(frame)
                misses = 0
                continue
            if len(frames) >= n_hint or not frames:
                break
            misses += 1
            if misses > 25:
                break
            repeated.append(len(frames))
            frames.append(frames[-1])
    finally:
        cap.release()
    if not frames:
        raise InputError(f"video {str(src)!r} has no decodable frame")
    if repeated and progress:
        print(f"warning: {len(repeated)} frame(s) did not decode and repeat the previous one: "
              f"{repeated[:10]}{' ...' if len(repeated) > 10 else ''}", file=log)
    n = len(frames)
    if focal_log is not None:
        focals = focal_per_frame(read_focal_log(focal_log), n, fps)
    else:
        focals = np.full(n, float(focal))
    t0 = time.perf_counter()
    written = 0
    with atomic_output(dst) as tmp:
        writer = None
        try:
            for i, out in enumerate(correct_stream(frames, focals, calibration, fit=fit)):
                if writer is None:
                    fourcc = cv2.VideoWriter_fourcc(*VIDEO_SUFFIXES[dst.suffix.lower()])
                    writer = cv2.VideoWriter(str(tmp), fourcc, fps, (out.shape[1], out.shape[0]))
                    if not writer.isOpened():
                        raise InputError(f"cannot write video {str(dst)!r} (codec for {dst.suffix} unavailable)")
                writer.write(out)
                written += 1
                if progress and (i % 10 == 0 or i == n - 1):
                    rate = (i + 1) / max(time.perf_counter() - t0, 1e-9)
                    print(f"\rcorrecting frame {i + 1}/{n} ({rate:.1f} frames/s)", end="", file=log, flush=True)
        finally:
            if writer is not None:
                writer.release()
        if progress:
            print(file=log)
    seconds = time.perf_counter() - t0
    return {"frames": written, "frames_in_header": n_hint, "repeated_frames": repeated, "seconds": seconds,
            "frames_per_s": written / seconds, "focal_mm": [float(focals.min()), float(focals.max())]}
