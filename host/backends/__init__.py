"""The corrector's backends: sibling rooms behind one interface.

A backend runs the correction kernel for frames of one layout; the
:class:`~zoomcorr.host.corrector.Corrector` keeps everything else (checks,
geometry, model, per-frame parameters, the lock). Three of them:

``opencl`` (:mod:`.opencl`)
    ``kernels/undistort*.cl`` through pyopencl: PoCL on the CPU (the kernel
    shaped by the device and the autotuner), the portable kernel on GPUs;
    takes pyopencl device arrays too.
``vulkan`` (:mod:`.vulkan`)
    ``kernels/undistort.wgsl`` through wgpu (Vulkan, Metal, D3D12; Mesa's
    lavapipe on the CPU).
``numpy`` (:mod:`.twin`)
    The NumPy twin (:func:`zoomcorr.host.reference.undistort_reference`),
    the specification the others are tested against: slow, for checks.

:func:`choose_backend` resolves ``"auto"`` (and ``ZOOMCORR_BACKEND``);
:func:`make_backend` builds one.
"""

from __future__ import annotations

import os

from ..errors import InputError

BACKENDS = ("opencl", "vulkan", "numpy", "auto")


class Backend:
    """The interface every backend offers (see the module's docstring).

    Built for ``height x width x channels`` frames of ``dtype``. ``frame``
    and ``batch`` write into ``result`` (host arrays, or the backend's own
    device arrays where ``device_arrays`` is true) and return it; the
    parameters arrive in the order of
    :data:`zoomcorr.host.kernelconfig.FRAME_PARAMS`, a batch's as rows.
    """

    name = "?"
    #: Whether the backend takes and returns pyopencl device arrays.
    device_arrays = False
    #: OpenCL context, queue and kernel configuration; None for the others.
    context = queue = config = None

    def __init__(self, height, width, channels, dtype):
        self.height, self.width, self.channels, self.dtype = height, width, channels, dtype

    def frame(self, frame, result, on_device, geometry, params, table, fill4):
        """Undistort one frame (``table``: the radial table, None where k2 = 0)."""
        raise NotImplementedError

    def batch(self, frames, result, on_device, geometry, params, tables, fill4):
        """Undistort ``len(frames)`` frames; ``params`` (N, len(FRAME_PARAMS)), ``tables`` (N, RADIAL_N)."""
        raise NotImplementedError

    def empty(self, shape, dtype):
        """A device array for results (backends with ``device_arrays``)."""
        raise InputError(f"the {self.name} backend has no device arrays")

    def device_name(self):
        raise NotImplementedError

    def build_info(self):
        """What was built: ``backend``, ``device``, ``kernel`` (a line), and the backend's own details."""
        raise NotImplementedError

    def describe(self):
        """One line: the backend, its device and its kernel."""
        info = self.build_info()
        return f"{info['backend']} on {info['device']}: {info['kernel']}"


def choose_backend(backend=None, context=None):
    """The backend a Corrector runs on: ``backend``, else ``ZOOMCORR_BACKEND``, else "auto".

    "auto": OpenCL when a context is given or its chosen device is a GPU;
    else Vulkan when wgpu sees a GPU adapter (not asked where Linux has no GPU device node); else
    OpenCL on the CPU.
    """
    backend = backend or os.environ.get("ZOOMCORR_BACKEND") or "auto"
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if context is not None and backend not in ("opencl", "auto"):
        raise InputError(f"an OpenCL context was given with backend={backend!r}; use one or the other")
    if backend != "auto":
        return backend
    if context is not None:
        return "opencl"
    import pyopencl as cl

    from ..device import choose_device

    try:
        if choose_device().type & cl.device_type.GPU:
            return "opencl"
    except Exception:  # noqa: BLE001, S110 - no OpenCL at all: see whether Vulkan has a GPU
        pass
    from .vulkan import no_gpu_nodes, probe_adapters

    if not no_gpu_nodes() and any(a["type"] in ("DiscreteGPU", "IntegratedGPU") for a in probe_adapters()):
        return "vulkan"
    return "opencl"


def make_backend(name, height, width, channels, dtype, *, context=None, queue=None, config=None, tune=False):
    """Build backend ``name`` (as :func:`choose_backend` returns) for one frame layout."""
    if name == "opencl":
        from .opencl import OpenCLBackend
        return OpenCLBackend(height, width, channels, dtype, context=context, queue=queue, config=config,
                             tune=tune)
    if config is not None:
        raise InputError(f"config is a KernelConfig of the OpenCL backend; the {name} backend takes none")
    if name == "vulkan":
        from .vulkan import VulkanBackend
        return VulkanBackend(height, width, channels, dtype)
    if name == "numpy":
        from .twin import NumpyBackend
        return NumpyBackend(height, width, channels, dtype)
    raise InputError(f"backend must be one of {', '.join(BACKENDS[:-1])}, got {name!r}")
