"""How the corrector's kernel is built and launched on a device: one frozen object.

Two device strategies, one file each in ``kernels/``:

``portable`` (``undistort_portable.cl``)
    One output pixel per work-item in standard OpenCL C: the readable
    reference build, and the one for GPUs.
``tuned`` (``undistort.cl``)
    The CPU build (PoCL): runs of 4, 8 or 16 pixels in vectors of that width,
    several runs per work-item, and for uint8 frames whole-word reads of the
    neighbours, gathered where the compiler targets AVX2 or AVX-512 (the
    kernel checks its ISA macros).

The shape follows the device, never a fixed machine: the run is the
device's native float vector width (PoCL reports 16 on AVX-512, 8 on AVX2,
4 on SSE and NEON), so no vector is wider than the machine's registers.
:meth:`KernelConfig.for_device` gives that shape, or the one the autotuner
(:mod:`zoomcorr.host.tuner`) timed fastest on this device before;
:meth:`KernelConfig.candidates` lists what the tuner times. ``ZOOMCORR_KERNEL=
portable|tuned`` overrides the strategy, ``ZOOMCORR_GATHER=0`` turns gathers off;
``zoomcorr info`` prints the configuration and the benchmarks record it.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import asdict, dataclass

import numpy as np

from .device import device_kind
from .errors import InputError
from .model import NODE_STEP, NODE_TOLERANCE, RADIAL_N
from .pixels import PIXEL_TYPES

#: The per-frame scalars of the kernels, in the order of their arguments and
#: of a batch's parameter rows (``kernels/frame.h``; passed as -D ZC_NPARAMS).
FRAME_PARAMS = ("k1", "k2", "ru2_scale", "xc", "yc", "x0", "y0", "sx", "sy")

STRATEGIES = {"portable": "undistort_portable.cl", "tuned": "undistort.cl"}
#: Vector widths (pixels per run) the tuned kernel is written for.
RUN_WIDTHS = (4, 8, 16)


def vector_width(device):
    """The widest of RUN_WIDTHS that the device's native float vectors hold (at least 4)."""
    native = int(getattr(device, "native_vector_width_float", 0) or 0)
    return max([w for w in RUN_WIDTHS if w <= native] or [RUN_WIDTHS[0]])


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
        Read uint8 neighbours with vector gathers (tuned kernel; the kernel
        itself reads them lane by lane where the compiler has no gathers).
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
        if self.strategy == "tuned" and self.run not in RUN_WIDTHS:
            raise InputError(f"the tuned kernel's run must be 4, 8 or 16 pixels, got {self.run}")
        if self.strategy == "tuned" and not 1 <= self.runs <= 8:
            raise InputError(f"runs per work-item must be 1..8, got {self.runs}")
        if self.strategy == "tuned" and (self.run, self.runs) == (4, 7):
            raise InputError("runs of 4 pixels take 1-6 or 8 runs per work-item (a work-item's nodes "
                             "must fit one vector), got 7")
        object.__setattr__(self, "local_size", tuple(int(v) for v in self.local_size))

    @classmethod
    def _strategy(cls, device, strategy):
        strategy = strategy or os.environ.get("ZOOMCORR_KERNEL") or ("tuned" if device_kind(device) == "cpu"
                                                                     else "portable")
        if strategy not in STRATEGIES:
            raise InputError(f"ZOOMCORR_KERNEL must be portable or tuned, got {strategy!r}")
        return strategy

    @classmethod
    def default_for(cls, device, dtype, strategy=None):
        """The shape that follows from the device alone (no tuning).

        Runs as wide as the device's native float vectors; four runs per
        work-item for uint8 (whose word reads make short code; eight run
        faster on some CPUs, but their build makes a cold start slower), two for
        uint16 / float32; gathers requested for uint8 (``ZOOMCORR_GATHER=0``:
        off).
        """
        if cls._strategy(device, strategy) == "portable":
            return cls("portable", 1, 1, False, (32, 8))
        uchar = np.dtype(dtype) == np.uint8
        return cls("tuned", vector_width(device), 4 if uchar else 2, uchar and _gathers_allowed(), (16, 8))

    @classmethod
    def for_device(cls, device, dtype, strategy=None, channels=None):
        """The configuration for ``device`` (a pyopencl.Device) and pixel ``dtype``.

        The tuner's choice for this device, pixel type and channel count
        where it has timed one (:func:`zoomcorr.host.tuner.tuned_config`),
        else :meth:`default_for`. ``strategy`` defaults to ``ZOOMCORR_KERNEL``,
        then to ``tuned`` on CPU devices and ``portable`` elsewhere.
        """
        default = cls.default_for(device, dtype, strategy)
        if default.strategy != "tuned" or channels is None:
            return default
        from .tuner import tuned_config

        found = tuned_config(device, dtype, channels)
        if found is None:
            return default
        return dataclasses.replace(found, gather=found.gather and _gathers_allowed())

    @classmethod
    def candidates(cls, device, dtype):
        """The tuned kernel's shapes the autotuner times, the device's default first.

        For uint8 four and eight runs per work-item, the word reads gathered
        and lane by lane; otherwise two, four and one; runs of half the native
        width. None wider than the device's native vectors.
        """
        base = cls.default_for(device, dtype, "tuned")
        out = [base]

        def add(**changes):
            c = dataclasses.replace(base, **changes)
            if c not in out:
                out.append(c)

        add(runs=8 if base.runs == 4 else 4)
        if base.gather:
            add(gather=False)
            add(gather=False, runs=8)
        else:
            add(runs=1)
        if base.run > RUN_WIDTHS[0]:
            add(run=base.run // 2, runs=min(8, base.runs * 2))
        return out

    @classmethod
    def from_dict(cls, d):
        """A configuration from :meth:`to_dict`'s output (the tuner's cache)."""
        try:
            return cls(str(d["strategy"]), int(d["run"]), int(d["runs"]), bool(d["gather"]),
                       tuple(int(v) for v in d["local_size"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"not a kernel configuration: {d!r} ({exc})") from None

    @property
    def source(self):
        """The kernel's file in ``kernels/``."""
        return STRATEGIES[self.strategy]

    @property
    def nodes(self):
        """Whether the kernel interpolates the inverse map of k2 frames between nodes (the tuned
        one; see :data:`zoomcorr.host.model.NODE_STEP`), as the twin with ``nodes=True``."""
        return self.strategy == "tuned"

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
                     PIXEL_UCHAR=int(np.dtype(dtype) == np.uint8), ZC_NODE_STEP=NODE_STEP,
                     ZC_NODE_TOL2=f"{float(np.float32(NODE_TOLERANCE) ** 2)!r}f")
        return d

    def to_dict(self):
        d = asdict(self)
        d["local_size"] = list(self.local_size)
        d["source"] = self.source
        return d

    def short(self):
        """A few words: ``run 8 x 4, gathers, wg 16x8`` (the tuner's table)."""
        if self.strategy == "portable":
            return f"portable, wg {self.local_size[0]}x{self.local_size[1]}"
        return (f"run {self.run} x {self.runs}, {'gathers' if self.gather else 'lane loads'}, "
                f"wg {self.local_size[0]}x{self.local_size[1]}")

    def describe(self):
        """One line for ``zoomcorr info``."""
        if self.strategy == "portable":
            return f"portable kernel ({self.source}): one pixel per work-item, work-groups {self.local_size}"
        return (f"tuned kernel ({self.source}): runs of {self.run} pixels, {self.runs} per work-item, "
                f"work-groups {self.local_size}, gathers {'requested' if self.gather else 'off'}")


def _gathers_allowed():
    return os.environ.get("ZOOMCORR_GATHER", "1") != "0"
