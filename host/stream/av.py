"""Video in and out through FFmpeg's libraries (PyAV): the ends of the ``correct`` pipeline.

:class:`VideoSource` opens whatever FFmpeg opens (files of any container,
MPEG-TS, ``rtsp://``, ``udp://``, ``srt://`` ...), decodes the first video
stream frame by frame and hands on the packets of the other streams (audio,
data such as KLV, subtitles) untouched. :class:`VideoSink` encodes the
corrected frames, by default in the input's codec family (H.264 stays H.264,
HEVC stays HEVC) at a high quality, with the input frames' timestamps (so
variable frame rates survive), and copies the other streams' packets and the
container's metadata. :func:`correct_video` joins them with
:func:`~zoomcorr.host.stream.runner.run_pipeline`.
"""

from __future__ import annotations

import re
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..focal import focal_source
from ..imageio import check_output_path, output_file
from .runner import Frame, Progress, run_pipeline
from .stage import PLANAR_420, FrameCorrection

#: The encoder of a decoded codec family, when the output keeps the input's.
ENCODERS = {"h264": "libx264", "hevc": "libx265", "av1": "libsvtav1", "vp9": "libvpx-vp9", "vp8": "libvpx",
            "mpeg4": "mpeg4", "mjpeg": "mjpeg", "mpeg2video": "mpeg2video", "prores": "prores_ks",
            "ffv1": "ffv1", "rawvideo": "rawvideo", "dnxhd": "dnxhd"}


#: Default constant rate factor of encoders that take one (visually lossless for x264/x265).
DEFAULT_CRF = {"libx264": 18, "libx265": 20, "libsvtav1": 28, "libvpx-vp9": 24, "libvpx": 10}


NETWORK_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "udp://", "srt://", "tcp://", "http://", "https://",
                   "rtp://")


def _av():
    try:
        import av
    except ImportError:  # pragma: no cover - a core dependency
        raise InputError("video needs PyAV (pip install av)") from None
    return av


def av_reason(exc):
    """FFmpeg's reason for an error, without PyAV's errno and file name around it."""
    text = getattr(exc, "strerror", None) or str(exc)
    return re.sub(r"^\[Errno -?\d+\]\s*", "", str(text)).split(": '")[0].strip()


def is_url(name):
    return str(name).lower().startswith(NETWORK_SCHEMES)


class VideoSource:
    """Decode the first video stream of ``url`` (a path or a network URL) frame by frame.

    Iterating yields :class:`~zoomcorr.host.stream.runner.Frame` objects (BGR
    uint8; uint16 for sources deeper than 8 bits; gray for gray sources) and
    the other streams' packets, in demuxing order. A packet that does not
    decode is skipped and counted (``decode_errors``).
    """

    def __init__(self, url, timeout=10.0, threads=None):
        av = _av()
        name = str(url)
        if not is_url(name) and not Path(name).is_file():
            raise InputError(f"video {name!r} does not exist or is not a file")
        try:
            self.container = av.open(name, timeout=timeout)
        except (av.error.FFmpegError, ValueError, OSError) as exc:
            raise InputError(f"{name!r} could not be opened as a video by FFmpeg: {av_reason(exc)}") from None
        self.name = name
        if not self.container.streams.video:
            self.container.close()
            raise InputError(f"{name!r} has no video stream")
        self.video = self.container.streams.video[0]
        self.video.thread_type = "AUTO"
        if threads:
            self.video.codec_context.thread_count = int(threads)
        cc = self.video.codec_context
        self.width, self.height = cc.width, cc.height
        if self.width < 2 or self.height < 2:
            self.container.close()
            raise InputError(f"{name!r}: its video stream has no usable frame size ({self.width}x{self.height})")
        fmt = self.video.format
        deep = fmt is not None and max((c.bits for c in fmt.components), default=8) > 8
        gray = fmt is not None and fmt.name.startswith("gray")
        #: the decoder's own pixel format
        self.native = cc.pix_fmt
        #: the format frames are handed on in (set before iterating): packed BGR or gray by
        #: default, or a 4:2:0 planar format (PLANAR_420) as decoded
        self.pix_fmt = ("gray16le" if deep else "gray") if gray else ("bgr48le" if deep else "bgr24")
        self.others = [s for s in self.container.streams
                       if s is not self.video and s.type in ("audio", "data", "subtitle")]
        rate = self.video.average_rate or self.video.guessed_rate
        self.rate = Fraction(rate) if rate else None
        self.duration_s = (float(self.container.duration) / 1e6 if self.container.duration else None)
        n = self.video.frames
        if not n and self.duration_s and self.rate:
            n = round(self.duration_s * float(self.rate))
        self.frames_hint = int(n or 0)
        self.decode_errors = 0

    def segment(self, start_pts, end_pts, index0, origin_pts):
        """Hand on only the frames with ``start_pts <= pts < end_pts`` (a keyframe-aligned part of the video).

        ``start_pts`` must be a keyframe's (decoding starts there); frames are
        numbered from ``index0`` and timed from ``origin_pts`` (the video's
        first frame), as in the whole video; the other streams are left out.
        """
        self._segment = (start_pts, end_pts, index0, origin_pts)
        self.others = []
        return self

    def __iter__(self):
        av = _av()
        tb = self.video.time_base
        lo, hi, index, origin = getattr(self, "_segment", (None, None, 0, None))
        if lo is not None:
            self.container.seek(lo, stream=self.video, backward=True, any_frame=False)
        start = None if origin is None else float(origin * tb)

        def frames():
            for packet in self.container.demux(self.video, *self.others):
                if packet.stream is not self.video:
                    if packet.dts is not None:
                        yield packet
                    continue
                try:
                    yield from packet.decode()
                except av.error.InvalidDataError:
                    self.decode_errors += 1
            try:
                yield from self.video.codec_context.decode(None)   # the frames the decoder still holds
            except (av.error.EOFError, av.error.InvalidDataError):
                pass

        for f in frames():
            if not isinstance(f, av.VideoFrame):
                yield f
                continue
            pts = f.pts if f.pts is not None else f.best_effort_timestamp
            if lo is not None and pts is not None and pts < lo:
                continue                                  # before the segment (an open GOP's lead-in)
            if hi is not None and pts is not None and pts >= hi:
                break                                     # presentation order: the segment is complete
            t = float(pts * tb) if pts is not None else index / float(self.rate or 25)
            start = t if start is None else start
            yield self._frame(f, index, t - start, pts)
            index += 1

    def _frame(self, f, index, t, pts):
        color = (f.colorspace, f.color_range, f.color_primaries, f.color_trc)
        image = f.to_ndarray(format=self.pix_fmt)
        return Frame(index, t, image, pts, self.video.time_base, color)

    def close(self):
        self.container.close()


def choose_encoder(source_codec, codec=None):
    """The encoder name for ``codec`` (an encoder or a family, e.g. "h264"), or the input's family."""
    av = _av()
    wanted = codec or ENCODERS.get(source_codec, "libx264")
    for name in (ENCODERS.get(wanted, wanted), wanted):
        try:
            c = av.codec.Codec(name, "w")
        except (av.error.FFmpegError, ValueError):
            continue
        if c.type != "video":
            raise InputError(f"codec {wanted!r} is not a video encoder")
        return c.name
    if codec:
        raise InputError(f"FFmpeg has no encoder {codec!r} (e.g. libx264, libx265, libsvtav1, mpeg4)")
    return "libx264"


class VideoSink:
    """Encode corrected frames into ``path`` (a file), copying the source's other streams.

    Parameters
    ----------
    path : Path
        Where to write (the container from its suffix).
    source : VideoSource
        Timing, codec family, other streams and metadata come from it.
    size : (int, int)
        Corrected frame (width, height).
    pix_fmt : str
        Pixel format of the corrected arrays (as the source decoded them).
    codec, crf, bitrate, preset : optional
        Encoder (or family), constant rate factor, bit rate (bit/s), preset.
    threads : int, optional
        The encoder's threads (default: FFmpeg's choice, all cores).
    """

    def __init__(self, path, source, size, pix_fmt, codec=None, crf=None, bitrate=None, preset=None,
                 log=sys.stderr, threads=None):
        av = _av()
        self.log = log
        try:
            self.out = av.open(str(path), "w")
        except (av.error.FFmpegError, ValueError) as exc:
            raise InputError(f"FFmpeg has no container for {Path(path).suffix!r} ({av_reason(exc)}); "
                             f"expected e.g. .mp4, .mkv, .mov, .ts, .avi") from None
        try:
            self._setup(source, size, pix_fmt, codec, crf, bitrate, preset, threads)
        except BaseException:
            self.out.close()
            raise

    def _setup(self, source, size, pix_fmt, codec, crf, bitrate, preset, threads):
        av = _av()
        src = source.video
        self.encoder = choose_encoder(src.codec_context.name, codec)
        w, h = size
        vs = self.out.add_stream(self.encoder, rate=source.rate or Fraction(25))
        enc_formats = [f.name for f in (av.codec.Codec(self.encoder, "w").video_formats or [])]
        want = src.codec_context.pix_fmt
        vs.pix_fmt = want if (not enc_formats or want in enc_formats) else enc_formats[0]
        # subsampled chroma needs even sizes: the odd last row or column is dropped
        sub = av.VideoFormat(vs.pix_fmt)
        self.crop = (w - w % 2, h - h % 2) if sub.name.startswith(("yuv420", "yuv422", "nv12", "yuvj4")) else (w, h)
        vs.width, vs.height = self.crop
        vs.time_base = src.time_base
        vs.codec_context.time_base = src.time_base
        opts = {}
        if preset:
            opts["preset"] = preset
        if bitrate:
            vs.bit_rate = int(bitrate)
        elif crf is not None or self.encoder in DEFAULT_CRF:
            if self.encoder not in DEFAULT_CRF:
                raise InputError(f"--crf applies to {', '.join(DEFAULT_CRF)}; encoder {self.encoder} "
                                 "takes --bitrate")
            opts["crf"] = str(crf if crf is not None else DEFAULT_CRF[self.encoder])
        else:
            # no rate factor: the input's bit rate, or 0.1 bit per pixel at 25 frames/s
            vs.bit_rate = int(src.bit_rate or source.container.bit_rate or 2.5 * w * h)
        if self.encoder in ("libx264", "libx265"):
            opts.setdefault("preset", "fast")
        vs.codec_context.options = opts
        if threads:
            vs.codec_context.thread_count = int(threads)
        self.video = vs
        self.pix_fmt = pix_fmt
        self.out.metadata.update({k: v for k, v in source.container.metadata.items()
                                  if k not in ("encoder", "major_brand", "minor_version", "compatible_brands")})
        supported = self.out.supported_codecs
        trust = src.codec_context.name in supported or vs.codec_context.name in supported
        self.copies, self.skipped = {}, []
        for s in source.others:
            name = s.codec_context.name if s.codec_context is not None else getattr(s, "name", None) or "?"
            if trust and name not in supported:
                self.skipped.append(f"#{s.index} {s.type} ({name})")
                continue
            try:
                o = self.out.add_stream_from_template(s)
            except (av.error.FFmpegError, ValueError, TypeError) as exc:
                self.skipped.append(f"#{s.index} {s.type} ({name}: {exc})")
                continue
            o.metadata.update(s.metadata)
            self.copies[s.index] = o
        if self.skipped:
            print(f"zoomcorr: warning: the output container {self.out.format.name} cannot hold stream(s) "
                  f"{', '.join(self.skipped)}; not copied", file=self.log)
        self.last_pts = None

    def write(self, frame, image):
        av = _av()
        w, h = self.crop
        if self.pix_fmt not in PLANAR_420 and (image.shape[1] != w or image.shape[0] != h):
            image = np.ascontiguousarray(image[:h, :w])
        vf = av.VideoFrame.from_ndarray(image, format=self.pix_fmt)
        if self.pix_fmt in PLANAR_420 and frame.color is not None:
            # the planes were corrected as they were: their colour tags still hold
            vf.colorspace, vf.color_range, vf.color_primaries, vf.color_trc = frame.color
        pts = frame.pts
        if pts is None or (self.last_pts is not None and pts <= self.last_pts):
            # no (or a repeated) timestamp: the next tick after the last one
            step = round(1 / (float(self.video.time_base) * float(self.video.average_rate or 25)))
            pts = (self.last_pts + max(step, 1)) if self.last_pts is not None else 0
        self.last_pts = pts
        vf.pts = pts
        vf.time_base = self.video.time_base
        for packet in self.video.encode(vf):
            self.out.mux(packet)

    def passthrough(self, packet):
        o = self.copies.get(packet.stream_index)
        if o is not None:
            packet.stream = o
            self.out.mux(packet)

    def close(self):
        try:
            for packet in self.video.encode(None):
                self.out.mux(packet)
        finally:
            self.out.close()


def correct_video(src, dst, params, focal=None, focal_log=None, *, focal_from=None, fit="same", size=None,
                  crop=None, fill=0, codec=None, crf=None, bitrate=None, preset=None, strict=False, progress=True,
                  planes=True, threads=None, on_frame=None, segment=None, log=sys.stderr, backend=None):
    """Correct a video (a file or a network stream) into a file, streaming.

    Decoding, correction and encoding run overlapped, one frame at a time:
    memory does not grow with the video's length. The output is written to
    a temporary file beside ``dst`` and renamed when complete, so an
    interruption leaves nothing under ``dst``.

    Parameters
    ----------
    src : str or Path
        Anything FFmpeg opens: a file (by content, whatever its name) or an
        ``rtsp://``, ``udp://``, ``srt://`` ... URL.
    dst : str or Path
        Output file; its suffix picks the container.
    params : Calibration or DivisionModel
    focal, focal_log, focal_from :
        With a calibration, exactly one: a focal length (mm, or a reading
        such as "hfov=33.5") for every frame, a CSV / DJI SRT log (a path or a
        :class:`~zoomcorr.host.focal.FocalLog`), or ``focal_from`` the video's
        own metadata: "klv" (MISB ST 0601 fields of view,
        :mod:`zoomcorr.host.klv`) or "telemetry" (the camera's lens metadata,
        :mod:`zoomcorr.host.telemetry`).
    fit, size, crop, fill, strict :
        As :class:`~zoomcorr.host.stream.stage.FrameCorrection`.
    codec, crf, bitrate, preset :
        Encoder choice (default: the input's codec family) and quality.
    progress : bool
        A progress bar on stderr (only when it is a terminal); warnings are
        printed to ``log`` either way.
    planes : bool
        Correct 4:2:0 video (yuv420p, yuvj420p, yuv420p10le) plane by plane as
        decoded, with ``fit`` "same" or "crop" and even sizes (default);
        else, or with ``planes=False``, through packed BGR (a colour
        conversion each way).
    threads : int, optional
        Decoder and encoder threads (default: FFmpeg's choice); the
        corrector's follow the OpenCL device (``POCL_MAX_PTHREAD_COUNT``).
    on_frame : callable, optional
        ``on_frame(frames_done)`` after each frame is written.
    segment : tuple, optional
        ``(start_pts, end_pts, index0, origin_pts)``: correct only that
        keyframe-aligned part, video only (see :meth:`VideoSource.segment`
        and :func:`keyframe_segments`); :func:`join_segments` joins the parts.

    Returns
    -------
    dict
        frames, seconds, frames_per_s (the whole loop), codec, copied and
        skipped streams, decode errors, focal range used, warnings.
    """
    from ..calibration import Calibration

    dst = Path(dst)
    check_output_path(dst, *([] if is_url(src) else [src]), suffixes=None)
    focal_src = focal_source(focal, focal_log, strict=strict, source=focal_from, video=src) \
        if isinstance(params, Calibration) else None
    if not isinstance(params, Calibration) and (focal is not None or focal_log is not None or focal_from):
        raise InputError("fixed parameters need no focal length; a focal length or log goes with a calibration")
    source = VideoSource(src, threads=threads)
    if segment is not None:
        source.segment(*segment)
    try:
        even = all(v % 2 == 0 for v in (source.width, source.height) + tuple(size or ()))
        if planes and source.native in PLANAR_420 and fit != "full" and even:
            source.pix_fmt = source.native
        stage = FrameCorrection(params, focal_src, (source.width, source.height), crop=crop, fit=fit, size=size,
                                fill=fill, strict=strict, backend=backend,
                                pix_fmt=source.pix_fmt if source.pix_fmt in PLANAR_420 else None)
        bar = Progress(source.frames_hint, enabled=progress, file=log)
        with output_file(dst, suffixes=None) as tmp:
            sink = VideoSink(tmp, source, stage.output_size, source.pix_fmt, codec=codec, crf=crf,
                             bitrate=bitrate, preset=preset, log=log, threads=threads)

            def done(k):
                bar(k)
                if on_frame is not None:
                    on_frame(k)
            try:
                n = run_pipeline(source, stage, sink, progress=done)
            finally:
                sink.close()
                seconds = bar.close()
            if n == 0:
                raise InputError(f"video {str(src)!r} has no decodable frame")
    finally:
        source.close()
    warnings = stage.warnings()
    if source.decode_errors:
        warnings.append(f"{source.decode_errors} packet(s) of the video did not decode and were skipped")
    for line in warnings:
        print(f"zoomcorr: warning: {line}", file=log)
    return {"frames": n, "frames_in_header": source.frames_hint, "seconds": seconds,
            "frames_per_s": n / max(seconds, 1e-9), "codec": sink.encoder, "corrected_as": source.pix_fmt,
            "size": list(sink.crop), "copied_streams": len(sink.copies), "skipped_streams": sink.skipped,
            "decode_errors": source.decode_errors,
            "focal_mm": [float(v) for v in stage.focal_used]
            if stage.calibration is not None and stage.calibration.zoom_key == "focal_mm" else None,
            "zoom_used": stage.zoom_used(),
            "warnings": warnings}
