"""How the corrector's kernel is built and launched on a device: one frozen object.

Two device strategies, one file each in ``kernels/``:

``portable`` (``undistort_portable.cl``)
    One output pixel per work-item in standard OpenCL C: the readable
    reference build, and the one for GPUs.
``tuned`` (``undistort.cl``)
    The CPU build (PoCL): runs of 16 pixels in AVX-512-wide vectors, four
    runs per work-item (two for uint16 / float32, whose plain loads make long
    code that builds slowly), and for uint8 frames AVX-512 gathers where the
    compiler targets them (the kernel checks). ``zoomcorr bench`` times the
    gathers on against off (``ZOOMCORR_GATHER=0`` turns them off).

:meth:`KernelConfig.for_device` picks the strategy by device kind (CPU:
tuned, others: portable; ``ZOOMCORR_KERNEL=portable|tuned`` overrides) and
the rest from the pixel type; ``zoomcorr info`` prints it and the
benchmarks record it.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np

from .device import device_kind
from .errors import InputError
from .model import RADIAL_N
from .pixels import PIXEL_TYPES

#: The per-frame scalars of the kernels, in the order of their arguments and
#: of a batch's parameter rows (``kernels/frame.h``; passed as -D ZC_NPARAMS).
FRAME_PARAMS = ("k1", "k2", "ru2_scale", "xc", "yc", "x0", "y0", "sx", "sy")

STRATEGIES = {"portable": "undistort_portable.cl", "tuned": "undistort.cl"}


@dataclass(frozen=True)
class KernelConfig:
    """Build options and launch shape of the corrector's kernel.

    Parameters
    ----------
    strategy : {"portable", "tuned"}
        Which kernel file (see the module's docstring).
    run : int
        Pixels per run, the vector width (1 for the portable kernel).
    runs : int
        Runs per work-item.
    gather : bool
        Read uint8 neighbours with AVX-512 gathers (tuned kernel; the kernel
        itself falls back to plain loads where the compiler lacks AVX-512).
    local_size : (int, int)
        Work-group size, fixed for every launch (PoCL compiles a kernel once
        per work-group size, so a size that followed the frame would recompile).
    """

    strategy: str
    run: int
    runs: int
    gather: bool
    local_size: tuple

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise InputError(f"kernel strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if self.strategy == "tuned" and self.run not in (8, 16):
            raise InputError(f"the tuned kernel's run must be 8 or 16 pixels, got {self.run}")

    @classmethod
    def for_device(cls, device, dtype, strategy=None):
        """The configuration for ``device`` (a pyopencl.Device) and pixel ``dtype``.

        ``strategy`` defaults to ``ZOOMCORR_KERNEL``, then to ``tuned`` on CPU
        devices and ``portable`` elsewhere. ``ZOOMCORR_GATHER=0`` turns the
        tuned kernel's gathers off.
        """
        kind = device_kind(device)
        strategy = strategy or os.environ.get("ZOOMCORR_KERNEL") or ("tuned" if kind == "cpu" else "portable")
        if strategy == "portable":
            return cls("portable", 1, 1, False, (32, 8))
        if strategy != "tuned":
            raise InputError(f"ZOOMCORR_KERNEL must be portable or tuned, got {strategy!r}")
        uchar = np.dtype(dtype) == np.uint8
        gather = uchar and os.environ.get("ZOOMCORR_GATHER", "1") != "0"
        return cls("tuned", 16, 4 if uchar else 2, gather, (16, 8))

    @property
    def source(self):
        """The kernel's file in ``kernels/``."""
        return STRATEGIES[self.strategy]

    @property
    def item_pixels(self):
        """Consecutive pixels of a row that one work-item writes."""
        return self.run * self.runs

    def defines(self, dtype, channels):
        """The ``-D`` options for frames of ``dtype`` with ``channels`` channels."""
        cl_type, is_float, _ = PIXEL_TYPES[np.dtype(dtype)]
        d = {"PIXEL_T": cl_type, "CN": int(channels), "PIXEL_FLOAT": int(is_float),
             "RADIAL_N": RADIAL_N, "ZC_NPARAMS": len(FRAME_PARAMS)}
        if self.strategy == "portable":
            d["ZC_PORTABLE"] = 1
        else:
            d.update(RUN=self.run, RUNS=self.runs, ZC_GATHER=int(self.gather),
                     PIXEL_UCHAR=int(np.dtype(dtype) == np.uint8))
        return d

    def to_dict(self):
        d = asdict(self)
        d["local_size"] = list(self.local_size)
        d["source"] = self.source
        return d

    def describe(self):
        """One line for ``zoomcorr info``."""
        if self.strategy == "portable":
            return f"portable kernel ({self.source}): one pixel per work-item, work-groups {self.local_size}"
        return (f"tuned kernel ({self.source}): runs of {self.run} pixels, {self.runs} per work-item, "
                f"work-groups {self.local_size}, gathers {'requested' if self.gather else 'off'}")
