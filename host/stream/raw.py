"""Raw frames through pipes: the ends of ``zoomcorr pipe`` (stdin -> corrected frames -> stdout)."""

from __future__ import annotations

import sys

import numpy as np

from ..errors import InputError
from ..focal import FocalLog
from .runner import Frame, run_pipeline
from .stage import PLANAR_420, FrameCorrection

#: Raw pixel formats of ``pipe``: channels and dtype.
PIX_FMTS = {"gray": (1, np.uint8), "bgr24": (3, np.uint8), "rgb24": (3, np.uint8), "bgra": (4, np.uint8),
            "rgba": (4, np.uint8), "gray16le": (1, np.dtype("<u2")), "bgr48le": (3, np.dtype("<u2"))}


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
