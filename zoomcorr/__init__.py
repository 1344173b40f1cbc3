"""zoomcorr: real-time lens distortion correction for zoom cameras, on OpenCL.

Public names::

    DivisionModel  the one-parameter division model (k1, xc, yc)
    Geometry       an output geometry (same / full / crop, or pinned)
    Corrector      the frame corrector, a plan reused per frame
    Calibration    a zoom lens's calibration file (samples, zoom law)
    ZoomLaw        distortion parameters as functions of the focal length
    fit_zoom_law   fit a ZoomLaw to per-focal-length samples
    estimate       estimate one image's parameters from its straight edges

Coordinates: pixel (0, 0) is the centre of the top-left pixel, x right, y
down; points are (N, 2) float64 arrays of (x, y); k1 in px^-2.
"""

from .calib.estimate import estimate
from .calib.zoomfit import fit_zoom_law
from .host.calibration import Calibration
from .host.corrector import Corrector
from .host.errors import DeviceError, DomainError, InputError, KernelBuildError, ZoomcorrError
from .host.geometry import Geometry
from .host.model import DivisionModel
from .host.zoomlaw import ZoomLaw

__version__ = "0.1.0"

__all__ = [
    "Corrector", "DivisionModel", "Geometry", "Calibration", "ZoomLaw", "fit_zoom_law", "estimate",
    "ZoomcorrError", "InputError", "DomainError", "DeviceError", "KernelBuildError",
]
