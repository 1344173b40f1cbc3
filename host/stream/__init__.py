"""Streams: frames from a source through the correction to a sink (``zoomcorr correct`` of a video, ``pipe``,
``batch``, the GStreamer element).

- :mod:`.stage`: :class:`Frame`, :class:`FrameCorrection` (one frame's correction), :func:`correct_stream`;
- :mod:`.runner`: :func:`run_pipeline` (bounded queues, first error re-raised), :class:`Progress`;
- :mod:`.av`: video through FFmpeg's libraries (PyAV): :class:`VideoSource`, :class:`VideoSink`,
  :func:`correct_video`;
- :mod:`.raw`: raw frames through pipes: :class:`RawSource`, :class:`RawSink`, :func:`correct_pipe`;
- :mod:`.segments`: long videos split at keyframes and joined by stream copy (batch).
"""

from .runner import Frame, Progress, run_pipeline
from .stage import PLANAR_420, FrameCorrection, correct_stream

__all__ = ["PLANAR_420", "Frame", "FrameCorrection", "Progress", "correct_stream", "run_pipeline"]
