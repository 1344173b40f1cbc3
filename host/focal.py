"""Focal-length sources: which focal length (or field of view, or zoom position) each frame was taken at.

Every source gives readings of one zoom key (``zoom_key``: "focal_mm",
"hfov_deg" or "zoom", :mod:`zoomcorr.host.zoomkey`), which the calibration
converts into its law's variable. The kinds, one interface
(:meth:`FocalSource.at`):

- :class:`ConstantFocal`: one reading for every frame;
- :class:`FocalLog` from a CSV with a header naming ``frame`` (or ``time_s``)
  and one of ``focal_mm``, ``hfov_deg``, ``zoom``;
- :class:`FocalLog` from the MISB ST 0601 KLV packets of the video itself
  (:mod:`zoomcorr.host.klv`), or from a camera's per-frame lens metadata
  (:mod:`zoomcorr.host.telemetry`);
- :class:`FocalLog` from DJI-style ``.SRT`` telemetry: subtitle blocks whose
  text holds ``[focal_len: 24.00]``, keyed by the block's start time.

A log is matched to frames by frame index (``frame``) or by the frame's time
from the start of the video (``time_s``, SRT). Between entries the focal
length is interpolated linearly; outside the log the nearest entry is held,
and the frames this happens to are counted (:meth:`FocalLog.uncovered`) so
that the caller can warn with the uncovered span, or refuse it (``strict``).
The SRT ``focal_len`` value is used as written: the calibration must use the
same convention (calibrate from frames of the same camera's telemetry).
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from .errors import InputError
from .zoomkey import KEYS, check_key, check_value, describe, from_law, to_law


class FocalSource:
    """Interface: ``at(index, time_s) -> reading`` (of ``zoom_key``) for frame ``index`` shown at ``time_s``."""

    #: what the readings are: "focal_mm", "hfov_deg" or "zoom"
    zoom_key = "focal_mm"

    def at(self, index, time_s):
        raise NotImplementedError

    def uncovered(self):
        """A one-line account of frames outside the source's span, or None (a constant covers all)."""


class ConstantFocal(FocalSource):
    """The same reading for every frame: a focal length (mm) unless ``zoom_key`` says otherwise."""

    def __init__(self, focal_mm, zoom_key="focal_mm"):
        self.zoom_key = check_key(zoom_key)
        if isinstance(focal_mm, str):
            self.zoom_key, focal_mm = parse_reading(focal_mm, "--focal")
        self.focal_mm = check_value(self.zoom_key, focal_mm,
                                    "focal length (mm)" if self.zoom_key == "focal_mm" else self.zoom_key)

    def at(self, index, time_s):
        return self.focal_mm

    def __repr__(self):
        return f"ConstantFocal({describe(self.zoom_key, self.focal_mm)})"


def parse_reading(text, what="reading"):
    """(zoom key, value) from "24", "24mm", "hfov=33.5" or "zoom=0.42"."""
    t = str(text).strip()
    name, sep, value = t.partition("=")
    if sep:
        keys = {"hfov": "hfov_deg", "hfov_deg": "hfov_deg", "zoom": "zoom", "focal": "focal_mm",
                "focal_mm": "focal_mm", "mm": "focal_mm"}
        key = keys.get(name.strip().lower())
        if key is None:
            raise InputError(f"{what} {text!r}: {name!r} is not a zoom key (expected 24mm, hfov=DEG or zoom=POS)")
    else:
        key, value = "focal_mm", t[:-2] if t.lower().endswith("mm") else t
    try:
        v = float(value)
    except ValueError:
        raise InputError(f"{what} {text!r}: {value.strip()!r} is not a number (expected 24mm, hfov=DEG or "
                         f"zoom=POS)") from None
    return key, check_value(key, v, f"{what} {text!r}:")


class FocalLog(FocalSource):
    """Focal lengths at increasing frame indices or times, interpolated between them.

    Parameters
    ----------
    key : {"frame", "time_s"}
        What ``keys`` count.
    keys, focal_mm : sequences of float
        Strictly increasing keys, positive focal lengths.
    name : str
        The log's name in messages.
    end : float, optional
        Where the log's coverage ends (for SRT, the last block's end time);
        the last key by default.
    strict : bool
        Raise :class:`InputError` for the first frame outside the log instead
        of holding the nearest entry.
    zoom_key : {"focal_mm", "hfov_deg", "zoom"}
        What the values are (focal lengths by default).
    notes : sequence of str
        Lines the log's reader had to say (packets left out, samples spread),
        reported with :meth:`uncovered`.
    """

    def __init__(self, key, keys, focal_mm, name="focal log", end=None, strict=False, zoom_key="focal_mm",
                 notes=()):
        if key not in ("frame", "time_s"):
            raise InputError(f"focal log key must be 'frame' or 'time_s', got {key!r}")
        self.key, self.name, self.strict = key, name, strict
        self.zoom_key = check_key(zoom_key)
        self.keys = np.asarray(keys, np.float64)
        self.focal_mm = np.asarray(focal_mm, np.float64)
        if self.keys.size == 0 or self.keys.shape != self.focal_mm.shape:
            raise InputError(f"{name} needs as many keys as focal lengths, and at least one")
        self.end = float(self.keys[-1] if end is None else end)
        # fields of view are interpolated in the law's variable (proportional to the focal length):
        # a zoom that moves the focal length evenly between two entries is followed exactly
        self._x = np.array([to_law(self.zoom_key, v) for v in self.focal_mm]) if self.zoom_key == "hfov_deg" \
            else self.focal_mm
        self.notes = [n for n in notes if n]
        self._outside = []      # (index, time_s) of frames outside the log
        self._n_outside = 0

    @property
    def span(self):
        """(first, last) key the log covers."""
        return float(self.keys[0]), self.end

    def at(self, index, time_s):
        t = float(index if self.key == "frame" else time_s)
        lo, hi = self.span
        # half a frame of slack at each end: a log sampled once per frame covers its frames
        if not lo - 1e-6 <= t <= hi + (0.5 if self.key == "frame" else 1e-3):
            if self.strict:
                raise InputError(f"frame {index} ({time_s:.3f} s) lies outside {self.name}, which covers "
                                 f"{self._describe(lo)}-{self._describe(hi)} (strict: refused)")
            self._n_outside += 1
            if len(self._outside) < 2:
                self._outside.append((index, time_s))
            else:
                self._outside[1] = (index, time_s)
        return from_law(self.zoom_key, float(np.interp(t, self.keys, self._x)))

    def _describe(self, v):
        return f"frame {v:g}" if self.key == "frame" else f"{v:.3f} s"

    def uncovered(self):
        lines = list(self.notes)
        if self._n_outside:
            (i0, t0), (i1, t1) = self._outside[0], self._outside[-1]
            lo, hi = self.span
            lines.append(f"{self._n_outside} frame(s) lie outside {self.name}, which covers {self._describe(lo)} "
                         f"to {self._describe(hi)}: frames {i0}-{i1} ({t0:.3f}-{t1:.3f} s) held the nearest entry "
                         f"(strict mode refuses this: --strict, or the element's strict property)")
        return " / ".join(lines) if lines else None

    def __repr__(self):
        return f"FocalLog({self.name}, {self.keys.size} entries by {self.key})"


def read_focal_log(path, strict=False):
    """A :class:`FocalLog` from a CSV or a DJI-style SRT file, told apart by content.

    Raises :class:`InputError` naming the line of a malformed entry.
    """
    p = Path(path)
    try:
        text = p.read_text(errors="replace")
    except OSError as exc:
        raise InputError(f"cannot read focal log {str(p)!r}: {exc.strerror or exc}") from None
    text = text.lstrip("\ufeff")
    if _SRT_TIME.search(text[:2000]):
        return _read_srt(text, p, strict)
    return _read_csv(text, p, strict)


def _read_csv(text, p, strict):
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise InputError(f"focal log {str(p)!r} is empty")
    header = [h.strip().lower() for h in rows[0]]
    key = "frame" if "frame" in header else "time_s" if "time_s" in header else None
    values = [k for k in KEYS if k in header]
    if key is None or len(values) != 1:
        raise InputError(f"focal log {str(p)!r} needs a header with 'frame' or 'time_s', and one of "
                         f"{', '.join(map(repr, KEYS))} (or SRT telemetry with focal_len); got {rows[0]}")
    zoom_key = values[0]
    ki, fi = header.index(key), header.index(zoom_key)
    entries = []
    for n, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            entries.append((n, float(row[ki]), float(row[fi])))
        except (IndexError, ValueError):
            raise InputError(f"focal log {p.name} line {n}: expected numbers in {key!r} and {zoom_key!r}, "
                             f"got {row}") from None
    keys, focals = _check_entries(entries, p.name, key, zoom_key)
    return FocalLog(key, keys, focals, name=f"focal log {p.name}", strict=strict, zoom_key=zoom_key)


_SRT_TIME = re.compile(r"(\d+):(\d\d):(\d\d)[,.](\d{1,3})\s*-->\s*(\d+):(\d\d):(\d\d)[,.](\d{1,3})")
_FOCAL_LEN = re.compile(r"focal_len\s*[:=]\s*([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?\d+)?)")


def _seconds(h, m, s, ms):
    return int(h) * 3600 + int(m) * 60 + int(s) + int(ms.ljust(3, "0")) / 1000


def _read_srt(text, p, strict):
    """DJI-style SRT: each block's start time and its ``focal_len`` value."""
    entries, end = [], None
    lines = text.splitlines()
    block_start = None
    for n, line in enumerate(lines, start=1):
        m = _SRT_TIME.search(line)
        if m:
            g = m.groups()
            block_start = (n, _seconds(*g[:4]))
            end = _seconds(*g[4:])
            continue
        f = _FOCAL_LEN.search(line)
        if f and block_start is not None:
            entries.append((n, block_start[1], float(f.group(1))))
            block_start = None
    if not entries:
        raise InputError(f"focal log {p.name}: SRT telemetry without any 'focal_len' field")
    keys, focals = _check_entries(entries, p.name, "time_s")
    return FocalLog("time_s", keys, focals, name=f"telemetry {p.name}", end=max(end, keys[-1]), strict=strict)


def _check_entries(entries, name, key, zoom_key="focal_mm"):
    """(keys, values) of ``(line, key, value)`` entries: keys increasing, values in ``zoom_key``'s domain."""
    if not entries:
        raise InputError(f"focal log {name!r} has no rows")
    keys, focals = [], []
    for n, k, f in entries:
        if not math.isfinite(k):
            raise InputError(f"focal log {name} line {n}: {key} {k:g} is not a finite number")
        try:
            check_value(zoom_key, f)
        except InputError as exc:
            raise InputError(f"focal log {name} line {n}: {exc}") from None
        if keys and k <= keys[-1]:
            raise InputError(f"focal log {name} line {n}: {key} {k:g} does not increase "
                             f"(previous {keys[-1]:g})")
        keys.append(k)
        focals.append(f)
    return keys, focals


#: The sources read from the video itself (``--focal-source``).
VIDEO_SOURCES = ("klv", "telemetry")


def check_source(source):
    """``source`` if it is one of VIDEO_SOURCES (or None); :class:`InputError` naming it otherwise."""
    if source is not None and source not in VIDEO_SOURCES:
        raise InputError(f"focal source must be one of {', '.join(VIDEO_SOURCES)}, got {source!r}")
    return source


def focal_source(focal=None, focal_log=None, strict=False, source=None, video=None):
    """The focal source of exactly one of a constant ``focal`` (mm, or "hfov=DEG", "zoom=POS"), a
    ``focal_log`` path, and a ``source`` read from ``video`` itself: "klv" (MISB ST 0601) or
    "telemetry" (the camera's per-frame lens metadata)."""
    if sum(v is not None for v in (focal, focal_log, source)) != 1:
        raise InputError("give exactly one of a fixed focal length (--focal F), a focal log "
                         "(--focal-log LOG.csv|.SRT) and the video's own metadata (--focal-source klv|telemetry)")
    if isinstance(focal_log, FocalSource):
        return focal_log
    if check_source(source) is not None:
        from .stream.av import is_url

        if video is None:
            raise InputError(f"--focal-source {source} reads a video's own metadata; an image needs --focal")
        if is_url(video):
            raise InputError(f"--focal-source {source} reads the metadata of a file before correcting it; for a "
                             f"live stream use the GStreamer element, whose klv pad takes tsdemux's KLV")
        if source == "klv":
            from .klv import read_klv
            return read_klv(video, strict=strict)
        from .telemetry import read_telemetry
        return read_telemetry(video, strict=strict)
    return ConstantFocal(focal) if focal is not None else read_focal_log(focal_log, strict=strict)


def path_at_focal(text, what, example, default=None, keyed=False):
    """(path, focal mm) from ``PATH@FOCAL_MM``; ``default`` where the text has no ``@``.

    With ``keyed``, (path, (zoom key, value)) from ``PATH@24mm``, ``PATH@hfov=33.5`` or ``PATH@zoom=0.42``.
    """
    path, sep, focal = text.rpartition("@")
    if not sep:
        if default is None:
            raise InputError(f"{what} {text!r} must be PATH@FOCAL_MM, e.g. {example}")
        path, focal = text, default
    if keyed:
        return path, parse_reading(focal, f"{what} {text!r}: zoom tag")
    try:
        return path, float(focal)
    except ValueError:
        raise InputError(f"{what} {text!r}: focal length {focal!r} is not a number (mm)") from None
