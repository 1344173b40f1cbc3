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
import os
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from .errors import InputError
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
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(data, fh, indent=2)
                fh.write("\n")
            os.replace(tmp, p)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return p

    @classmethod
    def paper_camera(cls):
        """The built-in default: the paper's camera (720x576, 3-50 mm, eqs. 15-17)."""
        return cls(PAPER_FRAME_SIZE, PAPER_LAW, [],
                   {"source": "Zhou & Liu 2015, eqs. (15)-(17), eq. (17) as corrected in NOTES.md"})
