"""The online side of zoomcorr: everything that runs in flight.

The division model and its domain, output geometry, device selection and
program building, and the frame corrector. Nothing here imports
:mod:`zoomcorr.calib`.

Coordinates, everywhere in the package: pixel (0, 0) is the *centre* of the
top-left pixel, x grows to the right and y downwards; point arrays are
``(N, 2)`` float64 arrays of ``(x, y)``. Distortion parameters are in pixels:
``k1`` in px^-2, the centre ``(xc, yc)`` in px.
"""

from .device import prepare_caches as _prepare_caches

_prepare_caches()
