"""One frame's correction in a stream: the stage between a source and a sink.

:class:`FrameCorrection` turns a :class:`Frame` into its corrected image: the
focal source gives the frame's focal length, the calibration (or a fixed
model, which :meth:`FrameCorrection.set_model` may change) its parameters,
one :class:`~zoomcorr.host.corrector.Corrector` plan the pixels. Planar
4:2:0 frames are corrected plane by plane, chroma at half size
(:meth:`~zoomcorr.host.geometry.Geometry.chroma`), with no colour
conversion. :func:`correct_stream` corrects frames held in memory.
"""

from __future__ import annotations

import warnings
import numpy as np

from ..corrector import Corrector
from ..errors import InputError
from ..focal import ConstantFocal, FocalSource
from ..zoomkey import describe_range, spread
from ..geometry import Geometry
from ..model import DivisionModel
from ..zoomlaw import FocalRangeWarning
from .runner import Frame

#: Planar 4:2:0 formats corrected plane by plane (no colour conversion): dtype, bits, range.
PLANAR_420 = {"yuv420p": (np.uint8, 8, "limited"), "yuvj420p": (np.uint8, 8, "full"),
              "yuv420p10le": (np.dtype("<u2"), 10, "limited")}


class FrameCorrection:
    """The correction stage: ``stage(frame) -> corrected image``.

    Parameters
    ----------
    params : Calibration, DivisionModel or callable
        A zoom calibration (the model follows the focal length), one fixed
        model of the frames as they come, or a function of the frames' width
        and height giving that model (e.g. with the centre at the frame's).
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
    backend : str, optional
        The Corrector's backend (opencl, vulkan, numpy, auto).
    tune : bool
        Tune the CPU kernel at the first frame if nothing is kept for it
        (default: a stream is long); :func:`correct_image` passes False.
    """

    def __init__(self, params, focal=None, frame_size=None, *, crop=None, fit="same", size=None, fill=0,
                 strict=False, pix_fmt=None, backend=None, tune=True):
        from ..backends import BACKENDS
        from ..calibration import Calibration

        if backend is not None and backend not in BACKENDS:
            raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend
        self.tune = tune            # a stream's first frame tunes the kernel (once per machine); one image does not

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
        if callable(params) and not isinstance(params, (Calibration, DivisionModel)):
            params = params(*self.frame_size)                   # a model given for the frames' size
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

    def zoom_used(self):
        """The span of readings the frames so far were corrected at, as text ("4.1-50 mm"); None if none."""
        if self.calibration is None or not np.isfinite(self.focal_used[0]):
            return None
        return describe_range(self.calibration.zoom_key, *self.focal_used)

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
            law = self.calibration.law
            lo, hi = law.focal_range_mm
            models = [self.view(law.at(x)) for x in spread(lo, hi, 48)]
        make = Geometry.full if self.fit == "full" else Geometry.crop
        return make(models, w, h, size=self.size)

    def model(self, index, time_s):
        """The model of frame ``index`` shown at ``time_s``."""
        if self.fixed is not None:
            return self.fixed
        law = self.calibration.law
        f = law.snap(self.calibration.variable(self.focal.at(index, time_s), self.focal.zoom_key))
        lo, hi = law.focal_range_mm
        if not lo <= f <= hi:
            if self.strict:
                raise InputError(f"frame {index}: {law.outside(f)} (strict: refused)")
            o = self._outside
            o[0] += 1
            o[1], o[2] = min(o[1], f), max(o[2], f)
            o[3] = index if o[3] is None else o[3]
            o[4] = index
            f = min(max(f, lo), hi)
        self.focal_used = [min(self.focal_used[0], f), max(self.focal_used[1], f)]
        return self.view(law.at(f))

    def __call__(self, frame, out=None):
        """The corrected image of ``frame`` (written into ``out`` if given, an array of the output's shape)."""
        img = frame.image
        if self.planar:
            return self._correct_planes(img, self.model(frame.index, frame.time_s))
        if self.corrector is None:
            w, h = self.frame_size
            if img.shape[1] != w or img.shape[0] != h:
                raise InputError(f"frames are {img.shape[1]}x{img.shape[0]}, expected {w}x{h}")
            self.corrector = Corrector(img.shape, img.dtype, fit=self.geometry or "same", fill=self.fill,
                                       tune=self.tune, backend=self.backend)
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
            gc = None if g is None else g.chroma()
            self._planes = (Corrector((h, w), dtype, fit=g or "same", fill=y, tune=self.tune, backend=self.backend),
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
            law = self.calibration.law
            what = "focal lengths" if law.key == "focal_mm" else "readings"
            lines.append(f"{n} frame(s) ({first}-{last}) had {what} {describe_range(law.key, lo_f, hi_f)}, outside "
                         f"the calibrated range {law.describe_range()}: the nearest end was used (strict mode "
                         f"refuses: --strict, or the element's strict property)")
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


def correct_image(image, params, focal=None, *, fit="same", size=None, crop=None, fill=0, strict=False,
                  backend=None):
    """One image corrected, as a frame of a video is: returns ``(corrected, model)``.

    ``params`` is a :class:`~zoomcorr.host.calibration.Calibration` (then
    ``focal`` in mm, or a reading such as "hfov=33.5" or "zoom=0.4", and ``crop`` if the image shows part of the calibrated
    frame) or a :class:`DivisionModel` of the image (or a function of its
    width and height giving one). ``fit="full"`` or ``"crop"`` is the
    geometry of this image's model, scaled to ``size`` if given.
    """
    from ..calibration import Calibration

    image = np.asarray(image)
    h, w = image.shape[:2]
    if isinstance(params, Calibration):
        if focal is None:
            raise InputError("an image needs its focal length (mm) with a calibration (--focal F; "
                             "--focal-log is for videos)")
        reading = focal if isinstance(focal, FocalSource) else ConstantFocal(focal)
        params, _ = params.model_at(reading.at(0, 0.0), (w, h), strict=strict, crop=crop, key=reading.zoom_key)
        crop = None
    stage = FrameCorrection(params, frame_size=(w, h), crop=crop, fit=fit, size=size, fill=fill, backend=backend,
                            tune=False)
    return stage(Frame(0, 0.0, np.ascontiguousarray(image))), stage.fixed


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
