"""Test clips: short H.264 videos made from frames, with an optional tone (tests, benchmarks, the demo)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from ..host.imageio import output_file
from ..host.stream.av import DEFAULT_CRF, _av


def write_video(path, frames, fps=25, codec="libx264", audio_hz=None, crf=18, metadata=None, gop=None, klv=None):
    """Write ``frames`` (BGR uint8 arrays) as a video, with a sine tone if ``audio_hz`` (for samples and tests).

    ``gop``: frames between keyframes (the encoder's default if None).
    ``klv``: ``(time_s, payload)`` pairs muxed as a KLV data stream with those
    presentation times (a ``.ts`` path: STANAG 4609-style MPEG-TS); a time of
    None writes the packet without one (asynchronous KLV).
    """
    av = _av()
    frames = list(frames)
    h, w = frames[0].shape[:2]
    klv = sorted(klv or (), key=lambda p: -1 if p[0] is None else p[0])
    with output_file(path, suffixes=None) as tmp:
        out = av.open(str(tmp), "w", format="mpegts" if Path(path).suffix.lower() == ".ts" else None)
        try:
            vs = out.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
            vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
            if codec in DEFAULT_CRF:
                vs.codec_context.options = {"crf": str(crf)}
            if gop:
                vs.codec_context.gop_size = int(gop)
            if metadata:
                out.metadata.update(metadata)
            a = None
            if audio_hz:
                a = out.add_stream("aac", rate=48000)
                a.layout = "mono"
            data = out.add_data_stream("klv") if klv else None
            pending = list(klv)

            def mux_klv(until):
                while pending and (pending[0][0] is None or pending[0][0] <= until):
                    t, payload = pending.pop(0)
                    pk = av.Packet(bytes(payload))
                    pk.stream, pk.time_base = data, Fraction(1, 90000)
                    if t is not None:
                        pk.pts = pk.dts = round(t * 90000)
                    out.mux(pk)
            for i, img in enumerate(frames):
                if data is not None:
                    mux_klv(i / fps)
                vf = av.VideoFrame.from_ndarray(img, format="bgr24")
                vf.pts = i
                vf.time_base = Fraction(1) / vs.codec_context.framerate if vs.codec_context.framerate \
                    else Fraction(1, fps)
                for p in vs.encode(vf):
                    out.mux(p)
            for p in vs.encode(None):
                out.mux(p)
            if data is not None:
                mux_klv(float("inf"))
            if a is not None:
                n = round(len(frames) / fps * 48000)
                t = np.arange(n) / 48000
                tone = (0.3 * np.sin(2 * np.pi * audio_hz * t)).astype(np.float32)
                for k in range(0, n, 1024):
                    chunk = tone[k:k + 1024].reshape(1, -1)
                    af = av.AudioFrame.from_ndarray(chunk, format="flt", layout="mono")
                    af.sample_rate = 48000
                    af.pts = k
                    for p in a.encode(af):
                        out.mux(p)
                for p in a.encode(None):
                    out.mux(p)
        finally:
            out.close()
    return Path(path)
