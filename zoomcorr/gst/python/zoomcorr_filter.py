"""``zoomcorr``: a GStreamer video filter that undistorts each frame, the zoom changing while playing.

Loaded by GStreamer's Python plugin loader (Debian: python3-gst-1.0 and
gstreamer1.0-python3-plugin-loader) from ``$(zoomcorr gst-plugin-path)/python``.
It is the correction stage of zoomcorr's video pipeline
(:class:`zoomcorr.host.stream.stage.FrameCorrection`) as a ``GstBase.BaseTransform``:
one corrector built per caps, the frame's stride honoured, timestamps and
other metadata untouched. ``focal-mm`` (and ``k1``, ``k2``, the centre) may
change while playing; each frame uses the values set when it is corrected.

The ``klv`` sink pad takes MISB ST 0601 KLV (``meta/x-klv``, as ``tsdemux``
gives it from a STANAG 4609 transport stream): linked, it drives the zoom.
Each frame is corrected at the field of view (tag 16) its presentation time
falls on, interpolated between the packets around it; a frame waits up to
``klv-wait`` ms for the packet after it, then holds the last one. Put a
``queue`` on each branch after the demuxer::

    udpsrc ... ! tsdemux name=d  d. ! queue ! h264parse ! avdec_h264 ! videoconvert
        ! zoomcorr name=z calib=lens.json ! ...   d. ! queue ! z.klv
"""

import threading
import time

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstBase", "1.0")
gi.require_version("GstVideo", "1.0")

from gi.repository import GLib, GObject, Gst, GstBase, GstVideo

Gst.init_python() if hasattr(Gst, "init_python") else Gst.init(None)

# isort: split
import numpy as np
from zoomcorr.host.errors import ZoomcorrError
from zoomcorr.host.focal import FocalSource

#: caps formats: channels of each
FORMATS = {"BGR": 3, "RGB": 3, "BGRx": 4, "GRAY8": 1}
KLV_CAPS = Gst.Caps.from_string("meta/x-klv")
CAPS = Gst.Caps.from_string(
    f"video/x-raw,format={{{','.join(FORMATS)}}},width=[2,2147483647],height=[2,2147483647],"
    "framerate=[0/1,2147483647/1]")
RW = GObject.ParamFlags.READWRITE
LIVE = RW | Gst.PARAM_MUTABLE_PLAYING


class ZoomcorrFilter(GstBase.BaseTransform):
    __gstmetadata__ = ("zoomcorr lens distortion correction", "Filter/Effect/Video",
                       ("Undistorts frames with the division model; follows a zoom lens's focal length "
                       "through a zoomcorr calibration"), "zoomcorr")
    __gsttemplates__ = (Gst.PadTemplate.new("src", Gst.PadDirection.SRC, Gst.PadPresence.ALWAYS, CAPS),
                        Gst.PadTemplate.new("sink", Gst.PadDirection.SINK, Gst.PadPresence.ALWAYS, CAPS),
                        Gst.PadTemplate.new("klv", Gst.PadDirection.SINK, Gst.PadPresence.ALWAYS, KLV_CAPS))
    __gproperties__ = {  # noqa: RUF012 - the class attribute PyGObject reads
        "calib": (str, "calibration", "zoomcorr calibration file (lens.json); with focal-mm", None, RW),
        "focal-mm": (float, "focal length", ("focal length of the frames (mm), with calib; may change "
                     "while playing"), 0.0, 1e6, 0.0, LIVE),
        "k1": (float, "k1", "distortion coefficient (px^-2), without calib", -1.0, 1.0, 0.0, LIVE),
        "k2": (float, "k2", "second coefficient (px^-4), without calib", -1.0, 1.0, 0.0, LIVE),
        "center-x": (float, "centre x", "distortion centre x (px), without calib; -1: frame centre",
                     -1.0, 1e6, -1.0, LIVE),
        "center-y": (float, "centre y", "distortion centre y (px), without calib; -1: frame centre",
                     -1.0, 1e6, -1.0, LIVE),
        "fit": (str, "fit", ("output geometry: same (default) or crop (largest valid rectangle, scaled to "
                "the frame size)"), "same", RW),
        "crop": (str, "crop", ("with calib: the part of the calibrated frame the frames show, X,Y,W,H or "
                               "center (then scaled to the frame size)"), None, RW),
        "fill": (float, "fill", "value of pixels with no source", 0.0, 65535.0, 0.0, RW),
        "strict": (bool, "strict", "refuse focal lengths outside the calibrated range", False, RW),
        "backend": (str, "backend", ("where the kernel runs: opencl, vulkan, numpy or auto (default: "
                                     "ZOOMCORR_BACKEND, else auto)"), None, RW),
        "klv-wait": (int, "KLV wait", ("with the klv pad linked: how long (ms) a frame waits for the KLV "
                     "packet after it before holding the last one"), 0, 60000, 500, RW),
    }

    def __init__(self):
        super().__init__()
        self.props_ = {"calib": None, "focal-mm": 0.0, "k1": 0.0, "k2": 0.0, "center-x": -1.0,
                       "center-y": -1.0, "fit": "same", "crop": None, "fill": 0.0, "strict": False,
                       "backend": None, "klv-wait": 500}
        self.calibration = None
        self.stage = None
        self._key = None
        self.layout = None
        self.frames = 0
        self.reading = ("focal_mm", 0.0)      # what the frame being corrected was taken at
        self._klv_init()
        _hand_over_floating(self)

    # -- the klv pad --------------------------------------------------------------
    def _klv_init(self):
        from zoomcorr.host.klv import Timeline

        self.timeline = Timeline()
        self.klv_lock = threading.Condition()
        self.klv_eos = False
        self.klv_bad = 0
        pad = Gst.Pad.new_from_template(self.get_pad_template("klv"), "klv")
        pad.set_chain_function_full(self._klv_chain)
        pad.set_event_function_full(self._klv_event)
        self.add_pad(pad)
        self.klvpad = pad

    def _klv_chain(self, pad, parent, buf):
        from zoomcorr.host.klv import KlvError, reading, split_packets

        ok, m = buf.map(Gst.MapFlags.READ)
        if not ok:
            return Gst.FlowReturn.OK
        try:
            packets, problems = split_packets(bytes(m.data))
        finally:
            buf.unmap(m)
        t = buf.pts if buf.pts != Gst.CLOCK_TIME_NONE else None
        for p in packets:
            try:
                hfov, _, _ = reading(p)
            except KlvError as exc:
                problems.append(str(exc))
                continue
            if t is None:
                problems.append("no PTS")
                continue
            with self.klv_lock:
                self.timeline.add(t, hfov)
                self.klv_lock.notify_all()
        if problems:
            self.klv_bad += len(problems)
            text = f"KLV packet at {t / Gst.SECOND if t is not None else float('nan'):.3f} s left out: {problems[0]}"
            if self.props_["strict"]:
                self._error(text + " (strict: refused)")
                return Gst.FlowReturn.ERROR
            if self.klv_bad == len(problems) or self.klv_bad % 100 < len(problems):   # the first, then 1 in 100
                self._warning(f"{text} ({self.klv_bad} so far); frames there take the packets around it")
        return Gst.FlowReturn.OK

    def _klv_event(self, pad, parent, event):
        if event.type in (Gst.EventType.EOS, Gst.EventType.FLUSH_START):
            with self.klv_lock:
                self.klv_eos = event.type == Gst.EventType.EOS
                self.klv_lock.notify_all()
        elif event.type == Gst.EventType.FLUSH_STOP:
            from zoomcorr.host.klv import Timeline
            with self.klv_lock:
                self.timeline, self.klv_eos = Timeline(), False
        return True                                   # nothing goes downstream from this pad

    def _klv_reading(self, pts):
        """The field of view at ``pts`` from the klv pad, waiting up to klv-wait for the packet after it."""
        deadline = time.monotonic() + self.props_["klv-wait"] / 1000
        with self.klv_lock:
            while not self.klv_eos and not self.timeline.covers(pts):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.klv_lock.wait(left)
            return self.timeline.at(pts)

    # -- properties -------------------------------------------------------------
    def do_get_property(self, prop):
        return self.props_[prop.name]

    def do_set_property(self, prop, value):
        self.props_[prop.name] = value
        if prop.name in ("calib", "fit", "crop", "fill", "strict"):
            self.calibration = None
            self.stage = None        # rebuilt (from the new settings) at the next frame

    # -- negotiation ------------------------------------------------------------
    def do_set_caps(self, incaps, outcaps):
        info = GstVideo.VideoInfo.new_from_caps(incaps)
        fmt = info.finfo.name
        if fmt not in FORMATS:
            return self._error(f"format {fmt} is not one of {', '.join(FORMATS)}")
        self.layout = (info.width, info.height, FORMATS[fmt], info.stride[0])
        self.stage = None
        return True

    # -- frames -----------------------------------------------------------------
    def _stage(self):
        from zoomcorr.host.calibration import Calibration, parse_crop
        from zoomcorr.host.errors import InputError
        from zoomcorr.host.stream.stage import FrameCorrection

        w, h, _, _ = self.layout
        p = self.props_
        if p["fit"] not in ("same", "crop"):
            raise InputError(f"fit must be 'same' or 'crop' (the element keeps the frame size), got {p['fit']!r}")
        if p["calib"]:
            if p["focal-mm"] <= 0 and not self.klvpad.is_linked():
                raise InputError("with calib, set focal-mm (the frames' focal length, mm), or link the klv pad")
            if self.calibration is None:
                self.calibration = Calibration.load(p["calib"])
            return FrameCorrection(self.calibration, _Focal(self), (w, h), crop=parse_crop(p["crop"]), fit=p["fit"],
                                   fill=p["fill"], strict=p["strict"], backend=p["backend"])
        return FrameCorrection(self._fixed_model(), frame_size=(w, h), fit=p["fit"], fill=p["fill"],
                               backend=p["backend"])

    def _fixed_model(self):
        from zoomcorr.host.model import DivisionModel

        w, h, _, _ = self.layout
        p = self.props_
        xc = p["center-x"] if p["center-x"] >= 0 else (w - 1) / 2
        yc = p["center-y"] if p["center-y"] >= 0 else (h - 1) / 2
        return DivisionModel(p["k1"], xc, yc, p["k2"])

    def _fixed_key(self):
        p = self.props_
        return None if p["calib"] else (p["k1"], p["k2"], p["center-x"], p["center-y"])

    def do_transform(self, inbuf, outbuf):
        from zoomcorr.host.stream.runner import Frame

        try:
            key = self._fixed_key()
            if self.stage is not None and key != self._key and key is not None and self.props_["fit"] == "same":
                self.stage.set_model(self._fixed_model())   # new parameters, the same corrector
                self._key = key
            if self.stage is None or key != self._key:
                self.stage, self._key = self._stage(), key
            self.reading = self._frame_reading(inbuf.pts)
            w, h, cn, stride = self.layout
            ok_in, src = inbuf.map(Gst.MapFlags.READ)
            if not ok_in:
                return self._flow_error("cannot map the input buffer")
            try:
                ok_out, dst = outbuf.map(Gst.MapFlags.WRITE)
                if not ok_out:
                    return self._flow_error("cannot map the output buffer")
                try:
                    frame = np.ascontiguousarray(_rows(src.data, w, h, cn, stride))  # a copy if rows are padded
                    target = _rows(dst.data, w, h, cn, stride)
                    outside = self.stage.frames_outside
                    if target.flags.c_contiguous:         # rows not padded: written in place
                        self.stage(Frame(self.frames, float("nan"), frame), out=target)
                    else:
                        target[...] = self.stage(Frame(self.frames, float("nan"), frame))
                    if not outside and self.stage.frames_outside:  # the first such frame: say it once
                        self._warning(self.stage.warnings()[0])
                finally:
                    outbuf.unmap(dst)
            finally:
                inbuf.unmap(src)
        except ZoomcorrError as exc:
            return self._flow_error(str(exc).splitlines()[0])
        self.frames += 1
        return Gst.FlowReturn.OK

    def _frame_reading(self, pts):
        """(zoom key, value) of the frame at ``pts``: from the KLV if the klv pad is linked, else focal-mm."""
        from zoomcorr.host.errors import InputError

        if self.props_["calib"] and self.klvpad.is_linked():
            hfov = self._klv_reading(pts) if pts != Gst.CLOCK_TIME_NONE else None
            if hfov is not None:
                return ("hfov_deg", hfov)
            if self.props_["focal-mm"] <= 0:
                raise InputError(f"no KLV field of view for the frame at {pts / Gst.SECOND:.3f} s (none reached "
                                 f"the klv pad within klv-wait), and focal-mm is not set")
        return ("focal_mm", self.props_["focal-mm"])

    # -- errors -----------------------------------------------------------------
    def _error(self, text):
        err = GLib.Error.new_literal(Gst.StreamError.quark(), f"zoomcorr: {text}", Gst.StreamError.FAILED)
        self.post_message(Gst.Message.new_error(self, err, text))
        return False

    def _warning(self, text):
        err = GLib.Error.new_literal(Gst.StreamError.quark(), f"zoomcorr: {text}", Gst.StreamError.FAILED)
        self.post_message(Gst.Message.new_warning(self, err, text))

    def _flow_error(self, text):
        self._error(text)
        return Gst.FlowReturn.ERROR


def _hand_over_floating(element):
    """Give GStreamer's element factory the floating reference it expects from a new element.

    The Python wrapper has sunk the new object's floating reference and keeps
    it; the factory wants one to hand to the bin (else it warns "The created
    element should be floating, this is probably caused by faulty bindings"
    and the element's count is off by one). So one more reference is taken
    and marked floating: the bin sinks that one, the wrapper keeps its own.
    PyGObject has no force_floating, hence GObject's C functions.
    """
    import ctypes

    lib = ctypes.CDLL("libgobject-2.0.so.0")
    get = ctypes.pythonapi.PyCapsule_GetPointer
    get.restype, get.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    ptr = ctypes.c_void_p(get(element.__gpointer__, None))
    lib.g_object_ref.restype = ctypes.c_void_p
    lib.g_object_ref(ptr)
    lib.g_object_force_floating(ptr)


class _Focal(FocalSource):
    """The element's reading of the frame being corrected (focal-mm, or the KLV's field of view)."""

    def __init__(self, element):
        self.element = element

    @property
    def zoom_key(self):
        return self.element.reading[0]

    def at(self, index, time_s):
        return self.element.reading[1]


def _rows(buf, w, h, cn, stride):
    """The ``h x w x cn`` pixels of a mapped buffer whose rows are ``stride`` bytes apart (a view)."""
    a = np.frombuffer(buf, np.uint8, count=stride * (h - 1) + w * cn)
    view = np.lib.stride_tricks.as_strided(a, (h, w, cn), (stride, cn, 1))
    return view[:, :, 0] if cn == 1 else view


GObject.type_register(ZoomcorrFilter)
__gstelementfactory__ = ("zoomcorr", Gst.Rank.NONE, ZoomcorrFilter)
