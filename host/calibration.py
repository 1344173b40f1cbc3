"""The calibration file: a lens's samples and zoom law, as versioned JSON.

Schema (version 2)::

    {
      "schema": "zoomcorr.calibration", "schema_version": 2,
      "frame_size": [width, height],
      "law": {... ZoomLaw.to_dict(): curves k1, k2, xc, yc, focal_range_mm ...},
      "samples": [{"focal_mm": f, "k1": k, "k2": k2, "xc": x, "yc": y,
                   "confident": true, "source": "templates/f4.1.png", ...}, ...],
      "provenance": {"created": ISO time, "tool": "zoomcorr 0.1.0", ...}
    }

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
from .imageio import atomic_output, check_output_path
from .zoomlaw import PAPER_FRAME_SIZE, PAPER_LAW, ZoomLaw

SCHEMA = "zoomcorr.calibration"
SCHEMA_VERSION = 2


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
    """

    frame_size: tuple
    law: ZoomLaw
    samples: list = field(default_factory=list)
    provenance: dict = field(default_factory=dict)

    def at(self, focal_mm, strict=False):
        """The :class:`DivisionModel` for a frame taken at ``focal_mm``."""
        return self.law.at(focal_mm, strict=strict)

    def to_dict(self):
        return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
                "frame_size": [int(v) for v in self.frame_size], "law": self.law.to_dict(),
                "samples": list(self.samples), "provenance": dict(self.provenance)}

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
        law = ZoomLaw.from_dict(d["law"], where + ".law")
        samples = d.get("samples", [])
        if not isinstance(samples, list) or not all(isinstance(s, dict) for s in samples):
            raise InputError(f"{where}.samples must be a list of objects")
        samples = [dict(s, k2=s.get("k2", 0.0)) for s in samples]   # version 1: k2 = 0
        prov = d.get("provenance", {})
        if not isinstance(prov, dict):
            raise InputError(f"{where}.provenance must be an object")
        return cls((w, h), law, samples, prov)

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
        p = Path(path)
        if not p.parent.resolve().is_dir():
            raise InputError(f"output folder {str(p.parent)!r} does not exist")
        data = self.to_dict()
        data["provenance"].setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        with atomic_output(p) as tmp:
            with open(tmp, "w") as fh:
                json.dump(data, fh, indent=2)
                fh.write("\n")
        return p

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
        import numpy as np

        model, (w, h) = self.model_at(focal_mm, size, strict)
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        src = model.distort_points(np.column_stack([xs.ravel(), ys.ravel()]), invalid="nan")
        src = np.where(np.isfinite(src), src, -1.0)
        return (src[:, 0].reshape(h, w).astype(np.float32), src[:, 1].reshape(h, w).astype(np.float32))

    def model_at(self, focal_mm, size=None, strict=False):
        """The :class:`DivisionModel` at ``focal_mm`` for frames of ``size`` (default: the calibration's)."""
        model = self.at(focal_mm, strict=strict)
        w0, h0 = self.frame_size
        if size is None or tuple(size) == (w0, h0):
            return model, (w0, h0)
        w, h = (int(v) for v in size)
        s = w / w0
        if w < 2 or h < 2 or abs(h / h0 - s) > 1.5 / min(h0, h):
            raise InputError(f"size {w}x{h} is not the calibration's {w0}x{h0} frame at another scale; "
                             "expected the same aspect ratio")
        return model.scaled(s), (w, h)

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

        p = check_output_path(path, suffixes=(".yaml", ".yml", ".xml"))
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
        with atomic_output(p) as tmp:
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
                   {"source": "Zhou & Liu 2015, eqs. (15)-(17), eq. (17) as corrected in NOTES.md"})
