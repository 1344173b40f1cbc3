"""The calibration file: a lens's samples and zoom law, as versioned JSON.

Schema (version 2)::

    {
      "schema": "zoomcorr.calibration", "schema_version": 2,
      "frame_size": [width, height],
      "law": {... ZoomLaw.to_dict(): curves k1, k2, xc, yc, focal_range_mm ...},
      "samples": [{"focal_mm": f, "k1": k, "k2": k2, "xc": x, "yc": y,
                   "confident": true, "source": "templates/f4.1.png", ...}, ...],
      "provenance": {"created": ISO time, "tool": "zoomcorr 0.1.0", ...},
      "zoom_key": "focal_mm",            # or "hfov_deg", "zoom" (optional; focal_mm by default)
      "sensor_width_mm": 6.17            # optional: converts focal length <-> field of view
    }

A law keyed by field of view or zoom position writes its range as ``range``
(in the law's variable, :mod:`zoomcorr.host.zoomkey`) instead of
``focal_range_mm``, and its samples carry the reading under the key's name.
Version 2 added k2 (px^-4) to the samples and the law. A version-1 file
still loads, as the one-parameter model (k2 = 0 everywhere); a file from a
newer schema version is refused, not misread.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from .errors import InputError
from .imageio import output_file
from .zoomkey import check_key, check_sensor_width, convert
from .zoomlaw import PAPER_FRAME_SIZE, PAPER_LAW, ErrorBand, ZoomLaw

SCHEMA = "zoomcorr.calibration"
SCHEMA_VERSION = 2


def parse_crop(text):
    """A crop as written by a user: "center" (or "centre") or "X,Y,W,H"; empty: None."""
    if not text:
        return None
    if text.strip().lower() in ("center", "centre"):
        return "center"
    try:
        box = tuple(float(v) for v in text.split(","))
    except ValueError:
        box = ()
    if len(box) != 4:
        raise InputError(f"crop must be X,Y,W,H (px of the calibrated frame) or 'center', got {text!r}")
    return box


@dataclass(frozen=True)
class FrameView:
    """Frames that show the calibrated frame's ``crop`` (x, y, w, h), resampled to ``size``.

    Calling it on a model of the calibrated frame gives the model of these
    frames: centre shifted by the crop's corner, then everything scaled by
    ``size / crop size`` (:meth:`DivisionModel.scaled`).
    """

    size: tuple
    crop: tuple

    @classmethod
    def of(cls, calibrated, size=None, crop=None):
        w0, h0 = (int(v) for v in calibrated)
        w, h = (w0, h0) if size is None else (int(v) for v in size)
        if w < 2 or h < 2:
            raise InputError(f"frame size must be at least 2x2, got {w}x{h}")
        if crop is None:
            box = (0.0, 0.0, float(w0), float(h0))
        elif isinstance(crop, str):
            if crop not in ("center", "centre"):
                raise InputError(f"crop must be X,Y,W,H or 'center', got {crop!r}")
            cw, ch = (w0, w0 * h / w) if w / h >= w0 / h0 else (h0 * w / h, h0)
            box = ((w0 - cw) / 2, (h0 - ch) / 2, float(cw), float(ch))
        else:
            try:
                box = tuple(float(v) for v in crop)
            except (TypeError, ValueError):
                box = ()
            if len(box) != 4:
                raise InputError(f"crop must be (x, y, w, h) of the calibrated frame, got {crop!r}")
            x, y, cw, ch = box
            if not (cw >= 2 and ch >= 2 and x >= 0 and y >= 0 and x + cw <= w0 + 1e-9 and y + ch <= h0 + 1e-9):
                raise InputError(f"crop {x:g},{y:g},{cw:g},{ch:g} does not lie inside the calibrated "
                                 f"{w0}x{h0} frame")
        x, y, cw, ch = box
        if abs((h / ch) / (w / cw) - 1) > 1.5 / min(h, ch):
            what = "the calibration's" if crop is None else f"the crop {cw:g}x{ch:g} of the calibration's"
            hint = "; give the part of the calibrated frame the frames show (--crop X,Y,W,H or --crop center)" \
                if crop is None else ""
            raise InputError(f"frames of {w}x{h} are not {what} {w0}x{h0} frame at another scale "
                             f"(aspect {w / h:.4f}, expected {cw / ch:.4f}){hint}")
        return cls((w, h), box)

    @property
    def identity(self):
        return self.crop[:2] == (0.0, 0.0) and self.size == tuple(int(v) for v in self.crop[2:])

    def __call__(self, model):
        if self.identity:
            return model
        x, y, cw, ch = self.crop
        return model.cropped(x, y).scaled(self.size[0] / cw, self.size[1] / ch)

    def back(self, model):
        """The model of the calibrated frame whose view is ``model`` (the inverse of calling the view)."""
        if self.identity:
            return model
        x, y, cw, ch = self.crop
        return model.scaled(cw / self.size[0], ch / self.size[1]).cropped(-x, -y)


@dataclass
class Calibration:
    """A zoom lens's calibration: frame size, zoom law, the samples it was fitted to.

    Parameters
    ----------
    frame_size : (int, int)
        (width, height) of the frames the law is for, px.
    law : ZoomLaw
    samples : list of dict
        One per template: focal_mm, k1, xc, yc, confident, source, ...
    provenance : dict
        Who made it and how.
    sensor_width_mm : float, optional
        The sensor's width (of the calibrated frame): with it, a law keyed by
        focal length takes fields of view and the other way round.
    band : ErrorBand, optional
        How far the law's correction may be off along its range (px at
        ``frame_size``): see :meth:`band_at`.
    """

    frame_size: tuple
    law: ZoomLaw
    samples: list = field(default_factory=list)
    provenance: dict = field(default_factory=dict)
    sensor_width_mm: float = None
    band: ErrorBand = None

    @property
    def zoom_key(self):
        """What the law is keyed by: "focal_mm", "hfov_deg" or "zoom"."""
        return self.law.key

    def variable(self, reading, key=None):
        """The law's variable for ``reading``, a value of ``key`` (the calibration's own by default)."""
        return convert(reading, self.zoom_key if key is None else key, self.zoom_key, self.sensor_width_mm)

    def at(self, reading, strict=False, key=None):
        """The :class:`DivisionModel` for a frame taken at ``reading``.

        ``reading`` is a focal length in mm, or a value of ``key`` ("focal_mm",
        "hfov_deg", "zoom"; the calibration's own key by default), converted
        with the sensor's width where the keys differ.
        """
        return self.law.at(self.variable(reading, key), strict=strict)

    def band_at(self, reading, key=None):
        """How far the correction at ``reading`` may be off (px at the calibrated frame size; None
        where the calibration carries no band). 90 % of held-out focal lengths of real zoom lenses
        fall within their band (``zoomcorr.calib.zoomprior``)."""
        return None if self.band is None else self.band.at(self.law.snap(self.variable(reading, key)))

    def to_dict(self):
        d = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
             "frame_size": [int(v) for v in self.frame_size], "law": self.law.to_dict(),
             "samples": list(self.samples), "provenance": dict(self.provenance)}
        if self.zoom_key != "focal_mm":
            d["zoom_key"] = self.zoom_key
        if self.sensor_width_mm is not None:
            d["sensor_width_mm"] = float(self.sensor_width_mm)
        if self.band is not None:
            d["band"] = self.band.to_dict()
        return d

    @classmethod
    def from_dict(cls, d, where="calibration"):
        if not isinstance(d, dict):
            raise InputError(f"{where} must be a JSON object, got {type(d).__name__}")
        if d.get("schema") != SCHEMA:
            raise InputError(f"{where} is not a zoomcorr calibration (schema {d.get('schema')!r}, expected {SCHEMA!r})")
        ver = d.get("schema_version")
        if not isinstance(ver, int):
            raise InputError(f"{where}: schema_version must be an integer, got {ver!r}")
        if ver > SCHEMA_VERSION:
            raise InputError(f"{where} has schema version {ver}, newer than this zoomcorr reads "
                             f"({SCHEMA_VERSION}); upgrade zoomcorr")
        try:
            w, h = (int(v) for v in d["frame_size"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{where}.frame_size must be [width, height]") from None
        if w < 2 or h < 2:
            raise InputError(f"{where}.frame_size must be at least 2x2, got {w}x{h}")
        if "law" not in d:
            raise InputError(f"{where} misses 'law'")
        key = check_key(d.get("zoom_key", "focal_mm"), f"{where}.zoom_key")
        sensor = check_sensor_width(d.get("sensor_width_mm"), f"{where}.sensor_width_mm")
        law = ZoomLaw.from_dict(d["law"], where + ".law", key=key).check(w, h, where + ".law")
        samples = d.get("samples", [])
        if not isinstance(samples, list) or not all(isinstance(s, dict) for s in samples):
            raise InputError(f"{where}.samples must be a list of objects")
        samples = [dict(s, k2=s.get("k2", 0.0)) for s in samples]   # version 1: k2 = 0
        prov = d.get("provenance", {})
        if not isinstance(prov, dict):
            raise InputError(f"{where}.provenance must be an object")
        band = ErrorBand.from_dict(d["band"], f"{where}.band") if d.get("band") is not None else None
        return cls((w, h), law, samples, prov, sensor, band)

    @classmethod
    def load(cls, path):
        """Read and validate a calibration file; :class:`InputError` naming what is wrong."""
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise InputError(f"cannot read calibration {str(p)!r}: {exc.strerror or exc}") from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"calibration {str(p)!r} is not valid JSON (line {exc.lineno}: {exc.msg})") from None
        return cls.from_dict(d, where=f"calibration {p.name}")

    def save(self, path):
        """Write the file atomically (temporary file in the same folder, then rename)."""
        data = self.to_dict()
        data["provenance"].setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        with output_file(path, suffixes=(".json",)) as tmp:
            tmp.write_text(json.dumps(data, indent=2) + "\n")
        return Path(path)

    def remap_maps(self, focal_mm, size=None, strict=False):
        """``cv2.remap`` maps of the correction at ``focal_mm``, for OpenCV users.

        ``cv2.remap(frame, mapx, mapy, cv2.INTER_LINEAR)`` then gives the
        corrector's ``fit="same"`` output (up to OpenCV's own resampling).

        Parameters
        ----------
        focal_mm : float
        size : (int, int), optional
            Frame (width, height): the calibration's by default, or another
            resolution of the same aspect (the model scaled to it).
        strict : bool
            Refuse a focal length outside the calibrated range.

        Returns
        -------
        mapx, mapy : ndarray, float32, shape (H, W)
            Source (x, y) of every output pixel; -1 where there is none.
        """
        from .geometry import point_map, remap_maps

        model, (w, h) = self.model_at(focal_mm, size, strict)
        return remap_maps(point_map(model, w, h, to="distorted"))

    def model_at(self, focal_mm, size=None, strict=False, crop=None, key=None):
        """The :class:`DivisionModel` at ``focal_mm`` (a reading of ``key``) for frames of ``size``
        (see :meth:`frames`)."""
        view = self.frames(size, crop)
        return view(self.at(focal_mm, strict=strict, key=key)), view.size

    def frames(self, size=None, crop=None):
        """How the calibration applies to frames of another size: a :class:`FrameView`.

        Parameters
        ----------
        size : (int, int), optional
            The frames' (width, height); the calibration's by default.
        crop : (x, y, w, h) or "center", optional
            The part of the calibrated frame the frames show, in calibrated
            pixels; "center" is the largest centred part with the frames'
            aspect. Without it, the frames must be the whole calibrated frame
            at some scale (same aspect ratio).
        """
        return FrameView.of(self.frame_size, size, crop)

    def export_opencv(self, path, focal_mm, strict=False):
        """Write an OpenCV FileStorage YAML whose K and D approximate the correction at ``focal_mm``.

        OpenCV's radial model ``r_d = r_u (1 + k1 s^2 + k2 s^4 + k3 s^6)``,
        ``s = r_u / f`` (tangential terms 0), fitted by least squares to the
        division model's inverse over the frame, with the principal point at
        the distortion centre and ``f`` the frame's larger side (a
        convention: any f gives the same map, the coefficients scale with
        it). The file also records ``image_width``, ``image_height`` and
        ``max_error_px``, the largest difference between OpenCV's
        ``initUndistortRectifyMap`` with them and :meth:`remap_maps`.

        Returns
        -------
        float
            That largest difference (px), over the output pixels with a source.
        """
        import cv2
        import numpy as np

        model = self.at(focal_mm, strict=strict)
        w, h = self.frame_size
        f = float(max(w, h))
        far = model.r_max(w, h)
        rd = np.linspace(1.0, far, 400)
        ru = rd / model.denominator(rd * rd)
        s2 = (ru / f) ** 2
        A = np.column_stack([s2, s2 ** 2, s2 ** 3]) * ru[:, None]   # errors in distorted px
        (k1b, k2b, k3b), *_ = np.linalg.lstsq(A, rd - ru, rcond=None)
        K = np.array([[f, 0, model.xc], [0, f, model.yc], [0, 0, 1]], np.float64)
        D = np.array([[k1b, k2b, 0.0, 0.0, k3b]], np.float64)
        mx, my = cv2.initUndistortRectifyMap(K, D, None, K, (w, h), cv2.CV_32FC1)
        ox, oy = self.remap_maps(focal_mm, strict=strict)
        ok = (ox >= 0) & (ox <= w - 1) & (oy >= 0) & (oy <= h - 1)
        err = float(np.max(np.hypot(mx - ox, my - oy)[ok])) if ok.any() else float("nan")
        with output_file(path, suffixes=(".yaml", ".yml", ".xml")) as tmp:
            fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
            fs.write("image_width", int(w))
            fs.write("image_height", int(h))
            fs.write("camera_matrix", K)
            fs.write("distortion_coefficients", D)
            fs.write("focal_mm", float(focal_mm))
            fs.write("max_error_px", err)
            fs.release()
        return err

    @classmethod
    def paper_camera(cls):
        """The built-in default: the paper's camera (720x576, 3-50 mm, eqs. 15-17)."""
        return cls(PAPER_FRAME_SIZE, PAPER_LAW, [],
                   {"source": "Zhou & Liu 2015, eqs. (15)-(17), eq. (17) as corrected in docs/paper-errata.md"})
