"""The OpenCL backend: ``kernels/undistort.cl`` (CPU, shaped by the device) or ``undistort_portable.cl``.

Owns the context and queue, the kernel configuration
(:class:`~zoomcorr.host.kernelconfig.KernelConfig`: the autotuner's choice or
the device's default, :mod:`zoomcorr.host.tuner`), the built program and its
kernels, and the device buffers. On CPU devices (PoCL) host arrays are used
in place (zero copy); elsewhere they are copied to reused device buffers and
back. pyopencl device arrays stay on the device.
"""

from __future__ import annotations

import os

import numpy as np

from ..device import build_program, default_context
from ..errors import InputError
from ..kernelconfig import FRAME_PARAMS, KernelConfig
from ..model import RADIAL_N
from . import Backend

#: The ISA macros the kernels report (``ZC_ISA_BITS`` of ``kernels/frame.h``), bit by bit.
ISA_BITS = ("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vbmi", "neon")


def _round_up(n, m):
    return (n + m - 1) // m * m


class OpenCLBackend(Backend):
    """The correction kernel built for one frame layout on an OpenCL device (see the module's docstring).

    Parameters
    ----------
    context, queue : optional
        Where to run; by default :func:`~zoomcorr.host.device.default_context`.
    config : KernelConfig, optional
        By default ``KernelConfig.for_device(device, dtype, channels=C)``.
    tune : bool
        Run the autotuner first if it has nothing kept for this layout's key.
    """

    name = "opencl"
    device_arrays = True

    def __init__(self, height, width, channels, dtype, *, context=None, queue=None, config=None, tune=False):
        import pyopencl as cl
        from pyopencl import cltypes

        super().__init__(height, width, channels, dtype)
        if context is None:
            context, default_queue = default_context()
            queue = queue or default_queue
        self.context = context
        self.queue = queue or cl.CommandQueue(context)
        if self.queue.properties & cl.command_queue_properties.OUT_OF_ORDER_EXEC_MODE_ENABLE:
            raise InputError("the Corrector's queue must run its commands in order (a launch follows the copies "
                             "before it), got one with OUT_OF_ORDER_EXEC_MODE_ENABLE")
        if tune and config is None:
            from ..tuner import ensure_tuned

            ensure_tuned(dtype, channels, self.context, self.queue)
        self.config = config or KernelConfig.for_device(self.queue.device, dtype, channels=channels)
        if not isinstance(self.config, KernelConfig):
            raise InputError(f"config must be a KernelConfig, got {type(self.config).__name__}")
        self._build_info = None
        self.program = build_program(context, self.config.source, self.config.defines(dtype, channels))
        # Kernel objects are kept: each `program.name` lookup makes a new one. Every scalar's type
        # is declared, the fill's too: pyopencl packs declared ones quickly, and sets an undeclared
        # one through a generic path, many times slower, on every launch.
        image_args = [None, np.int32, np.int32, np.int32, None, np.int32, np.int32, np.int32]
        self._k_frame = cl.Kernel(self.program, "undistort")
        self._k_frame.set_scalar_arg_dtypes(image_args + [None] + [np.float32] * len(FRAME_PARAMS) + [cltypes.float4])
        self._k_batch = cl.Kernel(self.program, "undistort_batch")
        self._k_batch.set_scalar_arg_dtypes(image_args + [np.int32, np.int32, None, None, cltypes.float4])
        # the radial table of a k2 = 0 frame is never read
        self._no_table = cl.Buffer(context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                                   hostbuf=np.zeros(RADIAL_N, np.float32))
        self._frame_elems = height * width * channels
        self._buffers = {}
        self._fill = (None, None)
        # CPU devices (PoCL) share the host's memory: frames are used in place there
        dev = self.queue.device
        self._host_memory = bool(dev.type & cl.device_type.CPU) and os.environ.get("ZOOMCORR_ZERO_COPY", "1") != "0"

    # -- what was built --------------------------------------------------------
    def device_name(self):
        return self.queue.device.name.strip()

    def build_info(self):
        """As the program's preprocessor saw it.

        Returns
        -------
        dict
            ``backend``, ``device``, ``kernel`` (the configuration's line),
            ``gathers`` (bool: vector gathers in use), ``run`` (pixels per
            run), ``runs`` (runs per work-item) and ``isa`` (the vector ISA
            macros the kernel compiler defined, e.g. ``["sse4.2", "avx",
            "avx2", "fma"]``).
        """
        import pyopencl as cl

        if self._build_info is None:
            res = np.zeros(4, np.int32)
            buf = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, res.nbytes)
            cl.Kernel(self.program, "build_info")(self.queue, (1,), None, buf)
            cl.enqueue_copy(self.queue, res, buf)
            isa = [name for bit, name in enumerate(ISA_BITS) if int(res[3]) >> bit & 1]
            self._build_info = {"backend": self.name, "device": self.device_name(), "kernel": self.config.describe(),
                                "gathers": bool(res[0]), "run": int(res[1]), "runs": int(res[2]), "isa": isa}
        return dict(self._build_info)

    # -- device arrays ---------------------------------------------------------
    def empty(self, shape, dtype):
        import pyopencl.array as cla

        return cla.empty(self.queue, shape, dtype)

    def check_device_frame(self, frames):
        if frames.context != self.context:
            raise InputError("device frame lives in another OpenCL context than the Corrector")

    # -- launches --------------------------------------------------------------
    def _buffer(self, key, nbytes, flags):
        """A device buffer of at least ``nbytes``, reused between calls."""
        import pyopencl as cl

        buf = self._buffers.get(key)
        if buf is None or buf.size < nbytes:
            buf = cl.Buffer(self.context, flags, max(int(nbytes), 1))
            self._buffers[key] = buf
        return buf

    def _small_buffer(self, key, array):
        """A reused device buffer holding ``array``: copied without waiting (the queue is in order, so
        the launch after it reads the copy; pyopencl keeps ``array`` alive until the copy is done)."""
        import pyopencl as cl

        buf = self._buffer(key, array.nbytes, cl.mem_flags.READ_ONLY)
        cl.enqueue_copy(self.queue, buf, array, is_blocking=False)
        return buf

    def _float4(self, fill4):
        """The fill's four values as one OpenCL ``float4`` scalar (the last one is kept)."""
        key = fill4.tobytes()
        if self._fill[0] != key:
            from pyopencl import cltypes

            self._fill = (key, np.frombuffer(key, np.float32).view(cltypes.float4)[0])
        return self._fill[1]

    def _global_size(self, geometry, n=None):
        lx, ly = self.config.local_size
        # each work-item writes config.item_pixels consecutive pixels of a row
        g = (_round_up(-(-geometry.width // self.config.item_pixels), lx), _round_up(geometry.height, ly))
        return (g + (n,), (lx, ly, 1)) if n is not None else (g, (lx, ly))

    def frame(self, frame, result, on_device, geometry, params, table, fill4):
        radial = self._no_table if table is None else self._small_buffer("radial", table)
        return self._launch(frame, result, on_device, geometry, [radial, *params, self._float4(fill4)])

    def batch(self, frames, result, on_device, geometry, params, tables, fill4):
        scalars = [self._small_buffer("tables", tables), self._small_buffer("params", params), self._float4(fill4)]
        return self._launch(frames, result, on_device, geometry, scalars, len(params))

    def _launch(self, frames, result, on_device, geometry, scalars, n=None):
        """Run one launch, a frame (``n`` None) or a batch of ``n``, and bring the result back."""
        import pyopencl as cl

        mf = cl.mem_flags
        zero_copy = not on_device and self._host_memory
        if on_device:
            src, dst = frames.data, result.data
        elif zero_copy:
            src = cl.Buffer(self.context, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=frames)
            dst = cl.Buffer(self.context, mf.WRITE_ONLY | mf.USE_HOST_PTR, hostbuf=result)
        else:
            src = self._buffer("src", frames.nbytes, mf.READ_ONLY)
            cl.enqueue_copy(self.queue, src, frames, is_blocking=False)
            dst = self._buffer("dst", result.nbytes, mf.WRITE_ONLY)
        gsize, lsize = self._global_size(geometry, n)
        images = (src, self.width * self.channels, self.width, self.height,
                  dst, geometry.width * self.channels, geometry.width, geometry.height)
        if n is None:
            self._k_frame(self.queue, gsize, lsize, *images, *scalars)
        else:
            out_elems = geometry.width * geometry.height * self.channels
            self._k_batch(self.queue, gsize, lsize, *images, self._frame_elems, out_elems, *scalars)
        if zero_copy:
            # wait for the kernel; the map makes its writes visible in `result` (the rule for USE_HOST_PTR)
            mapped, _ = cl.enqueue_map_buffer(self.queue, dst, cl.map_flags.READ, 0, result.shape,
                                              result.dtype, is_blocking=True)
            del mapped
            src.release()
            dst.release()
        elif not on_device:
            cl.enqueue_copy(self.queue, result, dst, is_blocking=True)
        return result
