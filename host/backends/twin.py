"""The NumPy backend: the twin (:func:`zoomcorr.host.reference.undistort_reference`) as a backend.

The specification of the kernels, computed plainly, frame by frame on the
host: for checks (``Corrector(..., backend="numpy")`` gives what every other
backend is tested against), not for speed.
"""

from __future__ import annotations

import numpy as np

from ..kernelconfig import FRAME_PARAMS
from ..model import DivisionModel
from ..reference import undistort_reference
from . import Backend


class NumpyBackend(Backend):
    name = "numpy"

    def frame(self, frame, result, on_device, geometry, params, table, fill4):
        # the model back from its kernel scalars (the twin makes its own radial table from it)
        v = dict(zip(FRAME_PARAMS, (float(p) for p in params)))
        model = DivisionModel(v["k1"], v["xc"], v["yc"], v["k2"])
        fill = [float(f) for f in np.asarray(fill4)[:self.channels]]
        result[...] = undistort_reference(np.asarray(frame), model, geometry, fill=fill)
        return result

    def batch(self, frames, result, on_device, geometry, params, tables, fill4):
        for i in range(len(params)):
            self.frame(frames[i], result[i], on_device, geometry, params[i], None, fill4)
        return result

    def device_name(self):
        return "the host (NumPy)"

    def build_info(self):
        return {"backend": self.name, "device": self.device_name(),
                "kernel": "the NumPy twin (zoomcorr.host.reference), frame by frame"}
