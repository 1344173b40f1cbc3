"""zoomcorr: real-time lens distortion correction for zoom cameras, on OpenCL (and Vulkan).

Public names::

    DivisionModel        the division model (k1, k2, centre)
    Geometry             an output geometry (same / full / crop, or pinned)
    Corrector            the frame corrector, a plan reused per frame
    Calibration          a zoom lens's calibration file (samples, zoom law)
    ZoomLaw              distortion parameters as functions of the focal length
    fit_zoom_law         fit a ZoomLaw to per-focal-length samples
    estimate             estimate one image's parameters from its straight edges
    estimate_joint       the same from several images of one focal length
    calibrate_templates  a Calibration from template images at several focal lengths
    calibrate_video      a Calibration from a zoom sweep and its focal log
    correct_video        correct a video file or stream, streaming (FFmpeg's libraries)
    correct_image        correct one image (a calibration at a focal length, or a fixed model)
    FrameCorrection      one frame's correction in a pipeline (a calibration and a focal source)
    run_pipeline         decode -> correct -> encode with bounded queues
    focal_source         a focal length per frame: a constant, a CSV or an SRT log
    correct_many         correct many videos on Ray (this machine or a cluster)
    tune                 time the CPU kernel's shapes here and keep the fastest

Coordinates: pixel (0, 0) is the centre of the top-left pixel, x right, y
down; points are (N, 2) float64 arrays of (x, y); k1 in px^-2.

The names of the ground side, video and batch are imported on first use,
so that ``import zoomcorr`` stays quick.
"""

from importlib import import_module

from .host.calibration import Calibration
from .host.corrector import Corrector
from .host.errors import DeviceError, DomainError, InputError, KernelBuildError, ZoomcorrError
from .host.geometry import Geometry
from .host.model import DivisionModel
from .host.zoomlaw import ZoomLaw

__version__ = "0.1.0"

#: Public names imported on first use: name -> module.
_LAZY = {
    "estimate": ".calib.estimate", "estimate_joint": ".calib.estimate", "fit_zoom_law": ".calib.zoomfit",
    "calibrate_templates": ".calib.calibrate", "calibrate_video": ".calib.calibrate",
    "correct_video": ".host.stream.av", "correct_image": ".host.stream.stage", "FrameCorrection": ".host.stream.stage", "run_pipeline": ".host.stream.runner",
    "focal_source": ".host.focal", "correct_many": ".batch", "tune": ".host.tuner",
}

__all__ = sorted([
    "Calibration", "Corrector", "DeviceError", "DivisionModel", "DomainError", "Geometry", "InputError",
    "KernelBuildError", "ZoomLaw", "ZoomcorrError", *_LAZY,
])


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'zoomcorr' has no attribute {name!r}")


def __dir__():
    return __all__
