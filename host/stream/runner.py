"""The stage runner: source -> correction -> sink, one frame at a time, overlapped.

A pipeline has three stages, each in its own thread, joined by bounded
queues, so that memory does not grow with the length of the video and the
slowest stage sets the rate:

- a **source** is an iterable of :class:`~zoomcorr.host.stream.stage.Frame`
  objects (and of other items, such as a container's audio packets, that
  travel through untouched);
- the **correction** is a callable, usually a
  :class:`~zoomcorr.host.stream.stage.FrameCorrection`;
- a **sink** has ``write(frame, image)`` and ``passthrough(item)``.

:func:`run_pipeline` runs the three and re-raises the first error of any
stage; :class:`Progress` is the progress bar the long jobs show.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np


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
