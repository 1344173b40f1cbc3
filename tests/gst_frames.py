"""appsrc -> zoomcorr -> appsink, frame by frame against the API (run by the system Python; see test_gst.py).

Usage: gst_frames.py LENS.json|fixed FORMAT WIDTH HEIGHT. Pushes frames one at a
time, pulls each result before the next, and changes ``focal-mm`` after the third
frame and the fifth (with ``fixed``: ``k1``, then the centre and ``k2``). Prints one JSON line: per frame, whether the element's output equals the
Corrector's on the same pixels with the focal length in force for that frame,
the output timestamps, and the strides seen.
"""

import json
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstApp", "1.0")
gi.require_version("GstVideo", "1.0")
from gi.repository import Gst, GstVideo

# isort: split
# GStreamer's libraries must be loaded before NumPy's or OpenCV's wheels: the other way
# round, a pipeline holding the Python element crashes (segmentation fault) on this system
import numpy as np
from zoomcorr.host.calibration import Calibration

from zoomcorr import Corrector, DivisionModel

CHANNELS = {"BGR": 3, "RGB": 3, "BGRx": 4, "GRAY8": 1}


def main(lens, fmt, w, h):
    Gst.init(None)
    w, h, cn = int(w), int(h), CHANNELS[fmt]
    pipe = Gst.parse_launch(
        f"appsrc name=src format=time caps=video/x-raw,format={fmt},width={w},height={h},framerate=25/1 "
        f"! zoomcorr name=z {'k1=-2e-6' if lens == 'fixed' else f'calib={lens} focal-mm=4.5'} "
        "! appsink name=sink sync=false")
    src, sink, z = pipe.get_by_name("src"), pipe.get_by_name("sink"), pipe.get_by_name("z")
    pipe.set_state(Gst.State.PLAYING)
    info = GstVideo.VideoInfo.new_from_caps(Gst.Caps.from_string(
        f"video/x-raw,format={fmt},width={w},height={h}"))
    stride = info.stride[0]
    cal = None if lens == "fixed" else Calibration.load(lens)
    rng = np.random.default_rng(1)
    shape = (h, w) if cn == 1 else (h, w, cn)
    corr = Corrector(shape, np.uint8)
    report = {"equal": [], "pts": [], "stride": stride}
    focals = [4.5, 4.5, 4.5, 20.0, 20.0, 40.0]
    fixed = [(-2e-6, 0.0, -1.0, -1.0)] * 3 + [(1.5e-6, 0.0, -1.0, -1.0)] * 2 + [(-1e-6, -4e-12, w / 3, h / 2)]
    for i, f in enumerate(focals):
        if cal is not None and z.get_property("focal-mm") != f:
            z.set_property("focal-mm", f)
        if cal is None:
            for name, v in zip(("k1", "k2", "center-x", "center-y"), fixed[i]):
                z.set_property(name, v)
        img = (rng.random(shape) * 255).astype(np.uint8)
        data = np.zeros(stride * h, np.uint8)
        rows = data.reshape(h, stride)
        rows[:, :w * cn] = img.reshape(h, w * cn)
        rows[:, w * cn:] = 77                                  # padding: must be left alone
        buf = Gst.Buffer.new_wrapped(data.tobytes())
        buf.pts, buf.duration = i * Gst.SECOND // 25, Gst.SECOND // 25
        src.emit("push-buffer", buf)
        sample = sink.emit("pull-sample")
        if sample is None:
            msg = pipe.get_bus().timed_pop_filtered(Gst.SECOND, Gst.MessageType.ERROR)
            pipe.set_state(Gst.State.NULL)
            raise SystemExit(f"no output for frame {i}: {msg.parse_error()[0].message if msg else 'no error'}")
        out = sample.get_buffer()
        _ok, m = out.map(Gst.MapFlags.READ)
        got = np.frombuffer(m.data, np.uint8).reshape(h, -1)[:, :w * cn].reshape(shape).copy()
        out.unmap(m)
        if cal is None:
            k1, k2, cx, cy = fixed[i]
            model = DivisionModel(k1, cx if cx >= 0 else (w - 1) / 2, cy if cy >= 0 else (h - 1) / 2, k2)
        else:
            model = cal.model_at(f, (w, h))[0]
        want = corr(img, model)
        report["equal"].append(bool(np.array_equal(got, want)))
        report["pts"].append(out.pts)
    src.emit("end-of-stream")
    pipe.set_state(Gst.State.NULL)
    print(json.dumps(report))


if __name__ == "__main__":
    main(*sys.argv[1:])
