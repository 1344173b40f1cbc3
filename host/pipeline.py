"""Streaming correction: source -> correction -> sink, one frame at a time, overlapped.

A pipeline has three stages, each in its own thread, joined by bounded
queues, so that memory does not grow with the length of the video and the
slowest stage sets the rate:

- a **source** is an iterable of :class:`Frame` objects (and of other items,
  such as a container's audio packets, that travel through untouched);
- the **correction** (:class:`FrameCorrection`) turns a frame into its
  corrected image: the focal source gives the frame's focal length, the
  calibration (or a fixed model) its parameters, one :class:`Corrector`
  plan the pixels;
- a **sink** has ``write(frame, image)`` and ``passthrough(item)``.

:func:`run_pipeline` runs the three; the ``correct`` (video) and ``pipe``
commands, the batch corrector and the GStreamer element are built on it.
:class:`RawSource` and :class:`RawSink` are the raw-frame ends of ``pipe``.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
import warnings
from dataclasses import dataclass

import numpy as np

from .corrector import Corrector
from .errors import InputError
from .focal import ConstantFocal, FocalLog, FocalSource
from .geometry import Geometry
from .model import DivisionModel
from .zoomlaw import FocalRangeWarning

#: Planar 4:2:0 formats corrected plane by plane (no colour conversion): dtype, bits, range.
PLANAR_420 = {"yuv420p": (np.uint8, 8, "limited"), "yuvj420p": (np.uint8, 8, "full"),
              "yuv420p10le": (np.dtype("<u2"), 10, "limited")}

#: Raw pixel formats of ``pipe``: channels and dtype.
PIX_FMTS = {"gray": (1, np.uint8), "bgr24": (3, np.uint8), "rgb24": (3, np.uint8), "bgra": (4, np.uint8),
            "rgba": (4, np.uint8), "gray16le": (1, np.dtype("<u2")), "bgr48le": (3, np.dtype("<u2"))}


@dataclass
class Frame:
    """One decoded frame: its index, its time (s from the first frame) and its pixels.

    ``pts`` and ``time_base`` are the container's timestamp, kept for the sink, and
    ``color`` its colour tags.
    """

    index: int
    time_s: float
    image: np.ndarray
    pts: int = None
    time_base: object = None
    color: tuple = None     # (colorspace, color_range, color_primaries, color_trc) of a decoded frame


class FrameCorrection:
    """The correction stage: ``stage(frame) -> corrected image``.

    Parameters
    ----------
    params : Calibration or DivisionModel
        A zoom calibration (the model follows the focal length) or one fixed
        model of the frames as they come.
    focal : FocalSource, optional
        Needed with a calibration.
    frame_size : (int, int)
        The frames' (width, height).
    crop : (x, y, w, h) or "center", optional
        The part of the calibrated frame that the frames show (see
        :meth:`Calibration.frames`).
    fit : {"same", "full", "crop"}
        Output geometry; "full" and "crop" are fixed for the whole sequence
        (over the calibrated focal range, or the fixed model).
    size : (int, int), optional
        Output (width, height) with ``fit`` "full" or "crop".
    fill : float or sequence
        One value, or B, G, R (for 4:2:0 frames converted to Y, Cb, Cr by BT.601).
    strict : bool
        Refuse focal lengths outside the calibrated range instead of
        holding the nearest end (and counting them, see :meth:`warnings`).
    pix_fmt : str, optional
        A key of :data:`PLANAR_420` when the frames are 4:2:0 planes stacked
        as PyAV stores them (``(H * 3 // 2, W)``: Y, then Cb, then Cr): each
        plane is corrected at its own resolution (chroma with the model at
        half scale), with no conversion to BGR and back. Else (default) the
        frames are arrays the :class:`Corrector` takes as they are.
    """

    def __init__(self, params, focal=None, frame_size=None, *, crop=None, fit="same", size=None, fill=0,
                 strict=False, pix_fmt=None, backend=None):
        from .backends import BACKENDS
        from .calibration import Calibration

        if backend is not None and backend not in BACKENDS:
            raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend

        if fit not in ("same", "full", "crop"):
            raise InputError(f"fit must be 'same', 'full' or 'crop', got {fit!r}")
        if size is not None and fit == "same":
            raise InputError("an output size needs fit 'full' or 'crop' (fit 'same' keeps the input's size)")
        if frame_size is None:
            raise InputError("FrameCorrection needs the frames' size (width, height)")
        self.frame_size = tuple(int(v) for v in frame_size)
        self.fit, self.size, self.fill, self.strict = fit, size, fill, strict
        if pix_fmt is not None and pix_fmt not in PLANAR_420:
            raise InputError(f"planar pixel format must be one of {', '.join(PLANAR_420)}, got {pix_fmt!r}")
        self.planar = pix_fmt
        self.calibration = params if isinstance(params, Calibration) else None
        if self.calibration is not None:
            if focal is None:
                raise InputError("a calibration needs a focal length source (--focal or --focal-log)")
            self.focal = focal if isinstance(focal, FocalSource) else ConstantFocal(focal)
            self.view = self.calibration.frames(self.frame_size, crop)
            self.fixed = None
        elif isinstance(params, DivisionModel):
            if crop is not None:
                raise InputError("--crop applies to a calibration's frame; with fixed parameters give "
                                 "them for the frames as they are")
            self.fixed = params.check_domain(*self.frame_size)
            self.focal = None
        else:
            raise InputError(f"params must be a Calibration or a DivisionModel, got {type(params).__name__}")
        self.geometry = self._geometry()
        self.output_size = (self.geometry.width, self.geometry.height) if self.geometry is not None \
            else self.frame_size
        if self.planar and (self.fit == "full" or any(v % 2 for v in self.frame_size + self.output_size)):
            raise InputError("4:2:0 planes need even frame and output sizes and fit 'same' or 'crop'")
        self.corrector = None
        self._planes = None
        self.focal_used = [np.inf, -np.inf]
        self._outside = [0, np.inf, -np.inf, None, None]   # count, lowest, highest focal, first/last index

    @property
    def frames_outside(self):
        """Frames so far whose focal length lay outside the calibrated range (the nearest end was used)."""
        return self._outside[0]

    def set_model(self, model):
        """New fixed parameters for the frames to come, the same corrector (fit "same" only)."""
        if self.fixed is None:
            raise InputError("set_model is for fixed parameters; a calibration's model follows the focal length")
        if self.fit != "same":
            raise InputError("set_model keeps the output geometry: it needs fit 'same'")
        self.fixed = model.check_domain(*self.frame_size)

    def _geometry(self):
        if self.fit == "same":
            return None
        w, h = self.frame_size
        if self.fixed is not None:
            models = [self.fixed]
        else:
            lo, hi = self.calibration.law.focal_range_mm
            models = [self.view(self.calibration.at(f)) for f in np.geomspace(lo, hi, 48)]
        make = Geometry.full if self.fit == "full" else Geometry.crop
        return make(models, w, h, size=self.size)

    def model(self, index, time_s):
        """The model of frame ``index`` shown at ``time_s``."""
        if self.fixed is not None:
            return self.fixed
        f = self.focal.at(index, time_s)
        lo, hi = self.calibration.law.focal_range_mm
        if not lo <= f <= hi:
            if self.strict:
                raise InputError(f"frame {index}: focal length {f:g} mm is outside the calibrated range "
                                 f"{lo:g}-{hi:g} mm (strict: refused)")
            o = self._outside
            o[0] += 1
            o[1], o[2] = min(o[1], f), max(o[2], f)
            o[3] = index if o[3] is None else o[3]
            o[4] = index
            f = min(max(f, lo), hi)
        self.focal_used = [min(self.focal_used[0], f), max(self.focal_used[1], f)]
        return self.view(self.calibration.at(f))

    def __call__(self, frame, out=None):
        """The corrected image of ``frame`` (written into ``out`` if given, an array of the output's shape)."""
        img = frame.image
        if self.planar:
            return self._correct_planes(img, self.model(frame.index, frame.time_s))
        if self.corrector is None:
            w, h = self.frame_size
            if img.shape[1] != w or img.shape[0] != h:
                raise InputError(f"frames are {img.shape[1]}x{img.shape[0]}, expected {w}x{h}")
            self.corrector = Corrector(img.shape, img.dtype, fit=self.geometry or "same", fill=self.fill, tune=True,
                                       backend=self.backend)
        return self.corrector(np.ascontiguousarray(img), self.model(frame.index, frame.time_s), out=out)

    def _correct_planes(self, img, model):
        """Y at full size, Cb and Cr at half size with the model at half scale, into one stacked array."""
        w, h = self.frame_size
        ow, oh = self.output_size
        dtype, bits, rng = PLANAR_420[self.planar]
        if img.shape != (h * 3 // 2, w) or img.dtype != np.dtype(dtype):
            raise InputError(f"{self.planar} frames must be {np.dtype(dtype)} ({h * 3 // 2}, {w}), "
                             f"got {img.dtype} {img.shape}")
        if self._planes is None:
            y, cb, cr = ycbcr_fill(self.fill, rng, bits)
            g = self.geometry
            # an output chroma sample (i + 0.5) / 2 below luma sample i: the luma geometry, halved
            gc = None if g is None else Geometry(ow // 2, oh // 2, g.x0 / 2 + 0.25 * (g.sx - 1),
                                                 g.y0 / 2 + 0.25 * (g.sy - 1), g.sx, g.sy)
            self._planes = (Corrector((h, w), dtype, fit=g or "same", fill=y, tune=True, backend=self.backend),
                            Corrector((h // 2, w // 2), dtype, fit=gc or "same", fill=cb, backend=self.backend),
                            Corrector((h // 2, w // 2), dtype, fit=gc or "same", fill=cr, backend=self.backend))
        out = np.empty((oh * 3 // 2, ow), dtype)
        q, qo = h * w // 4, oh * ow // 4
        flat_in, flat_out = img.reshape(-1), out.reshape(-1)
        planes_in = (img[:h], flat_in[h * w:h * w + q].reshape(h // 2, w // 2),
                     flat_in[h * w + q:].reshape(h // 2, w // 2))
        planes_out = (out[:oh], flat_out[oh * ow:oh * ow + qo].reshape(oh // 2, ow // 2),
                      flat_out[oh * ow + qo:].reshape(oh // 2, ow // 2))
        half = model.scaled(0.5)
        for corr, src, dst, m in zip(self._planes, planes_in, planes_out, (model, half, half)):
            corr(src, m, out=dst)
        return out

    def warnings(self):
        """One line per thing the user should know about the run (focal range, log coverage)."""
        lines = []
        n, lo_f, hi_f, first, last = self._outside
        if n:
            lo, hi = self.calibration.law.focal_range_mm
            lines.append(f"{n} frame(s) ({first}-{last}) had focal lengths {lo_f:g}-{hi_f:g} mm, outside the "
                         f"calibrated range {lo:g}-{hi:g} mm: the nearest end was used (--strict refuses)")
        if self.focal is not None and self.focal.uncovered():
            lines.append(self.focal.uncovered())
        return lines


def ycbcr_fill(fill, rng="limited", bits=8):
    """A fill given as one value or B, G, R, as (Y, Cb, Cr) of BT.601 ``rng`` range at ``bits`` bits."""
    v = np.asarray(fill, np.float64).ravel()
    if v.size not in (1, 3) or not np.all(np.isfinite(v)):
        raise InputError(f"fill must be one finite number or three (B, G, R), got {fill!r}")
    b, g, r = (np.repeat(v, 3) if v.size == 1 else v) / 255.0
    luma = 0.299 * r + 0.587 * g + 0.114 * b
    cb, cr = (b - luma) / 1.772, (r - luma) / 1.402
    if rng == "full":
        ycc = (255 * luma, 128 + 255 * cb, 128 + 255 * cr)
    else:
        ycc = (16 + 219 * luma, 128 + 224 * cb, 128 + 224 * cr)
    scale = 2 ** (bits - 8)
    return tuple(float(np.clip(round(c * scale), 0, 2 ** bits - 1)) for c in ycc)


class _Stop(Exception):
    """Another stage failed: this one stops."""


def _put(q, item, stop):
    while True:
        if stop.is_set():
            raise _Stop
        try:
            q.put(item, timeout=0.1)
            return
        except queue.Full:
            continue


def _get(q, stop):
    while True:
        if stop.is_set():
            raise _Stop
        try:
            return q.get(timeout=0.1)
        except queue.Empty:
            continue


_END = object()


def run_pipeline(source, correct, sink, depth=4, progress=None):
    """Run source -> correct -> sink with the stages overlapped in threads.

    Parameters
    ----------
    source : iterable
        :class:`Frame` objects, and other items to pass through in order.
    correct : callable
        ``correct(frame) -> image``.
    sink : object
        ``sink.write(frame, image)`` for frames, ``sink.passthrough(item)``
        for the rest; called from the calling thread.
    depth : int
        Items each queue holds: with the three stages' own, at most
        ``2 * depth + 3`` frames exist at a time.
    progress : callable, optional
        ``progress(frames_done)`` after each frame is written.

    Returns
    -------
    int
        Frames written. The first error of any stage is raised here, after
        the other stages have stopped.
    """
    decoded, corrected = queue.Queue(depth), queue.Queue(depth)
    stop = threading.Event()
    errors = []

    def guarded(fn):
        def run():
            try:
                fn()
            except _Stop:
                pass
            except BaseException as exc:  # noqa: BLE001 - any error, Ctrl-C too, is re-raised by the caller
                errors.append(exc)
                stop.set()
        return run

    def read():
        for item in source:
            _put(decoded, item, stop)
        _put(decoded, _END, stop)

    def work():
        while True:
            item = _get(decoded, stop)
            if item is _END:
                break
            _put(corrected, (item, correct(item)) if isinstance(item, Frame) else (item, None), stop)
        _put(corrected, _END, stop)

    threads = [threading.Thread(target=guarded(fn), name=f"zoomcorr-{fn.__name__}", daemon=True)
               for fn in (read, work)]
    for t in threads:
        t.start()
    written = 0
    try:
        while True:
            try:
                got = _get(corrected, stop)
            except _Stop:
                break
            if got is _END:
                break
            item, image = got
            if image is None:
                sink.passthrough(item)
                continue
            sink.write(item, image)
            written += 1
            if progress is not None:
                progress(written)
    except BaseException:
        stop.set()
        raise
    finally:
        for t in threads:
            t.join(timeout=30)
    if errors:
        raise errors[0]
    return written


class Progress:
    """A progress bar on stderr (tqdm): true rate and ETA; silent when stderr is not a terminal."""

    def __init__(self, total=None, enabled=True, desc="correcting", file=None):
        from tqdm import tqdm

        file = file or sys.stderr
        self.t0 = time.perf_counter()
        self.bar = tqdm(total=total or None, unit="frame", desc=desc, file=file, dynamic_ncols=True,
                        disable=(None if enabled else True), mininterval=0.5)
        self.done = 0

    def __call__(self, n):
        self.bar.update(n - self.done)
        self.done = n

    def close(self):
        self.bar.close()
        return time.perf_counter() - self.t0


class RawSource:
    """Raw frames of one size and pixel format, read from a binary stream (``pipe``'s stdin)."""

    def __init__(self, stream, width, height, pix_fmt="bgr24", fps=None):
        if pix_fmt not in PIX_FMTS and pix_fmt not in PLANAR_420:
            raise InputError(f"pixel format {pix_fmt!r} is not one of {', '.join([*PIX_FMTS, *PLANAR_420])}")
        if width < 2 or height < 2:
            raise InputError(f"frame size must be at least 2x2, got {width}x{height}")
        if pix_fmt in PLANAR_420:
            if width % 2 or height % 2:
                raise InputError(f"{pix_fmt} frames need an even size, got {width}x{height}")
            dtype = PLANAR_420[pix_fmt][0]
            self.shape = (height * 3 // 2, width)
        else:
            channels, dtype = PIX_FMTS[pix_fmt]
            self.shape = (height, width) if channels == 1 else (height, width, channels)
        self.stream, self.fps = stream, fps
        self.dtype = np.dtype(dtype)
        self.nbytes = int(np.prod(self.shape)) * self.dtype.itemsize

    def __iter__(self):
        index = 0
        while True:
            buf = bytearray(self.nbytes)
            view, got = memoryview(buf), 0
            while got < self.nbytes:
                n = self.stream.readinto(view[got:])
                if not n:
                    break
                got += n
            if got == 0:
                return
            if got < self.nbytes:
                raise InputError(f"input ended inside frame {index}: {got} of {self.nbytes} bytes "
                                 f"(frame size or pixel format wrong?)")
            image = np.frombuffer(buf, self.dtype).reshape(self.shape)
            yield Frame(index, index / self.fps if self.fps else float("nan"), image)
            index += 1


class RawSink:
    """Corrected frames as raw bytes on a binary stream (``pipe``'s stdout), nothing else."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, frame, image):
        try:
            self.stream.write(np.ascontiguousarray(image).data)
        except BrokenPipeError:
            raise InputError(f"the output pipe was closed after {frame.index} frame(s)") from None

    def passthrough(self, item):  # raw streams carry nothing else
        pass

    def close(self):
        try:
            self.stream.flush()
        except BrokenPipeError:
            pass


def correct_pipe(stdin, stdout, width, height, params, pix_fmt="bgr24", focal=None, fps=None, crop=None,
                 fit="same", fill=0, strict=False, log=sys.stderr, backend=None):
    """Correct raw frames from ``stdin`` to ``stdout`` (the ``pipe`` command); returns frames done.

    The output frames have the input's size and format: ``fit`` is "same"
    or "crop" (the largest valid rectangle over the sequence, scaled to
    the input size).
    """
    if fit not in ("same", "crop"):
        raise InputError(f"pipe keeps the frame size: fit must be 'same' or 'crop', got {fit!r}")
    if isinstance(focal, FocalLog) and focal.key == "time_s" and not fps:
        raise InputError(f"{focal.name} is keyed by time: give --fps for the raw frames")
    source = RawSource(stdin, width, height, pix_fmt, fps)
    stage = FrameCorrection(params, focal, (width, height), crop=crop, fit=fit, fill=fill, strict=strict,
                            pix_fmt=pix_fmt if pix_fmt in PLANAR_420 else None, backend=backend)
    sink = RawSink(stdout)
    try:
        n = run_pipeline(source, stage, sink)
    finally:
        sink.close()
    for line in stage.warnings():
        print(f"zoomcorr: warning: {line}", file=log)
    return n


def correct_stream(frames, focals, calibration, fit="same", fill=0, size=None, crop=None):
    """Correct an iterable of frames, one focal length each (in the calling thread).

    Parameters
    ----------
    frames : iterable of ndarray
        All of one size, dtype and channel count.
    focals : iterable of float
        Focal length (mm) of each frame.
    calibration : Calibration
    fit : {"same", "full", "crop"}
        With "full" or "crop", one geometry for the whole sequence, covering
        (or valid for) the law over the calibrated focal range.
    size, crop :
        As :class:`FrameCorrection`.

    Yields
    ------
    ndarray
        The corrected frames, all of one size.
    """
    stage = None
    for i, (image, f) in enumerate(zip(frames, focals)):
        if stage is None:
            stage = FrameCorrection(calibration, _Focals(), (image.shape[1], image.shape[0]), crop=crop,
                                    fit=fit, size=size, fill=fill)
        stage.focal.current = f
        yield stage(Frame(i, float("nan"), image))
    if stage is not None:
        for line in stage.warnings():
            warnings.warn(line, FocalRangeWarning, stacklevel=2)


class _Focals(FocalSource):
    """The focal length the caller just set (for :func:`correct_stream`)."""

    current = None

    def at(self, index, time_s):
        return self.current
