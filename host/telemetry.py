"""Per-frame lens metadata of cinema and consumer cameras, through Gyroflow's ``telemetry-parser``.

``pip install telemetry-parser`` (optional). It reads the metadata that
Sony (rtmd), Blackmagic RAW, RED, GoPro, DJI, Insta360 and others record in
their files; ``Parser(path).telemetry()`` gives one dict per metadata
sample, ``{group: {tag: value}}``. zoomcorr takes the focal length from the
``Lens`` group (``FocalLength``, mm) of every sample that has one; a 35 mm
equivalent is not the lens's own focal length and is not taken.

The library's Python output carries no sample times: where the file holds
as many samples as the video has frames (Sony, Blackmagic and RED write one
per frame) sample ``i`` is frame ``i``; otherwise the samples are spread
evenly over the video's duration and a warning line says so.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import InputError
from .focal import FocalLog

#: (group, tag) pairs holding the lens's focal length in mm, in order of preference.
FOCAL_TAGS = (("Lens", "FocalLength"),)


def _number(value):
    """A float from a tag's value (a number, or a one-entry list or dict of one); None otherwise."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, (list, tuple)) and len(value) == 1:
        return _number(value[0])
    if isinstance(value, dict) and len(value) == 1:
        return _number(next(iter(value.values())))
    return None


def focal_lengths(samples):
    """(index, focal mm) of the samples (telemetry-parser's output) that give the lens's focal length."""
    out = []
    for i, sample in enumerate(samples or ()):
        if not isinstance(sample, dict):
            continue
        for group, tag in FOCAL_TAGS:
            v = _number((sample.get(group) or {}).get(tag)) if isinstance(sample.get(group), dict) else None
            if v is not None and math.isfinite(v) and v > 0:
                out.append((i, v))
                break
    return out


def from_samples(samples, frames=None, duration_s=None, name="telemetry", strict=False):
    """A focal log from telemetry-parser's samples for a video of ``frames`` frames lasting ``duration_s``."""
    found = focal_lengths(samples)
    if not found:
        groups = sorted({g for s in samples or () if isinstance(s, dict) for g in s})
        raise InputError(f"{name}: the camera's metadata has no per-frame focal length (Lens/FocalLength); "
                         f"its groups: {', '.join(groups) or 'none'}")
    n = len(samples)
    idx = np.array([i for i, _ in found], np.float64)
    focal = np.array([f for _, f in found], np.float64)
    if frames and abs(n - frames) <= max(1, frames // 100):
        return FocalLog("frame", idx, focal, name=name, end=float(n - 1), strict=strict)
    if not duration_s:
        raise InputError(f"{name}: {n} metadata samples, and the video's frame count and duration are unknown: "
                         f"the samples cannot be matched to frames")
    note = (f"{name} holds {n} metadata samples for {frames or 'an unknown number of'} frames: they were spread "
            f"evenly over the video's {duration_s:.2f} s")
    if strict:
        raise InputError(note + " (strict: refused)")
    step = duration_s / n
    return FocalLog("time_s", idx * step, focal, name=name, end=float(duration_s), strict=strict, notes=[note])


def read_telemetry(video, strict=False):
    """The focal log of ``video``'s own lens metadata (telemetry-parser)."""
    try:
        import telemetry_parser
    except ImportError:
        raise InputError("--focal-source telemetry needs Gyroflow's telemetry-parser "
                         "(pip install 'zoomcorr[telemetry]' or pip install telemetry-parser)") from None
    name = Path(str(video)).name
    try:
        samples = telemetry_parser.Parser(str(video)).telemetry()
    except (OSError, ValueError, RuntimeError) as exc:
        raise InputError(f"telemetry-parser cannot read {name!r}: {exc}") from None
    from .stream.av import VideoSource

    src = VideoSource(video)
    try:
        frames, duration = src.frames_hint, src.duration_s
    finally:
        src.close()
    return from_samples(samples, frames, duration, name=f"lens metadata of {name}", strict=strict)
