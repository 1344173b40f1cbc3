"""The frame corrector: a plan built once and reused for every frame."""

from __future__ import annotations

import os
import threading

import numpy as np

from .device import build_program, default_context, device_kind
from .errors import InputError
from .geometry import Geometry, resolve_geometry
from .model import DivisionModel
from .pixels import PIXEL_TYPES, describe, fill_values, frame_layout

#: Work-group size (x, y) per device kind. Kept fixed for every launch: PoCL
#: compiles a kernel once per work-group size, so a size that followed the
#: frame would recompile.
LOCAL_SIZE = {"cpu": (16, 8), "other": (32, 4)}
#: Pixels per run (-D RUN, the vector width) and runs per work-item (-D RUNS)
#: of kernels/undistort.cl. On a CPU, 16 pixels fill an AVX-512 vector, and
#: four independent runs per work-item let the core overlap their latencies.
PIXELS_PER_RUN = {"cpu": 16, "other": 8}
RUNS_PER_ITEM = {"cpu": 4, "other": 1}
#: ... and for uint16 / float32 frames on a CPU (plain loads: long code, built faster)
RUNS_PER_ITEM_WIDE = 2
#: -D ZC_PORTABLE: standard OpenCL C only (no x86 compiler builtins)
PORTABLE = {"cpu": 0, "other": 1}


def kernel_options(device, dtype):
    """Build options of ``undistort.cl`` for ``device`` and pixel ``dtype``.

    On CPU devices: runs of 16 pixels, four per work-item (two for uint16 and
    float32), and for uint8 frames AVX-512 gathers where the compiler targets
    them (the kernel checks). ``ZOOMCORR_GATHER=0`` turns the gathers off
    (plain loads, as on a GPU).

    Returns
    -------
    dict
        ``RUN``, ``RUNS``, ``ZC_GATHER``, ``PIXEL_UCHAR`` and ``ZC_PORTABLE`` defines.
    """
    kind = device_kind(device)
    uchar = np.dtype(dtype) == np.uint8
    gather = uchar and kind == "cpu" and os.environ.get("ZOOMCORR_GATHER", "1") != "0"
    runs = RUNS_PER_ITEM[kind] if uchar or kind != "cpu" else RUNS_PER_ITEM_WIDE
    return {"RUN": PIXELS_PER_RUN[kind], "RUNS": runs, "ZC_GATHER": int(gather), "PIXEL_UCHAR": int(uchar),
            "ZC_PORTABLE": PORTABLE[kind]}


def gathers_in_use(context=None):
    """Whether uint8 correctors on ``context``'s device read with AVX-512 gathers.

    Asked of the corrector's own program (:meth:`Corrector.build_info`), so
    it is the kernel's preprocessor test that answers.
    """
    if context is None:
        context, _ = default_context()
    return Corrector((16, 16), np.uint8, context=context).build_info()["gathers"]


def _round_up(n, m):
    return (n + m - 1) // m * m


class Corrector:
    """Undistort frames of one shape and dtype on an OpenCL device.

    A plan: the program is built, the kernels made and the device buffers
    allocated once; every call then only copies the frame, sets the frame's
    parameters as kernel arguments and launches. The parameters may change on
    every frame.

    Parameters
    ----------
    shape : tuple of int
        Frame shape ``(H, W)`` for gray or ``(H, W, C)`` with C = 1, 3 or 4
        (BGR / BGRA, as OpenCV).
    dtype : dtype-like
        uint8, uint16 or float32.
    fit : {"same", "full", "crop"} or Geometry
        Output geometry (see :mod:`zoomcorr.host.geometry`). A name is
        evaluated per call from that call's model, so with ``full`` or
        ``crop`` the output size can change with the zoom; pass a
        :class:`Geometry` (e.g. ``Geometry.full(models, W, H)`` over a whole
        zoom range) to pin it for a sequence.
    fill : float or sequence of float
        Value of output pixels with no source, for all channels or per channel.
    context, queue : pyopencl.Context, pyopencl.CommandQueue, optional
        Where to run; by default the device :func:`~zoomcorr.host.device.choose_device`
        picks (a GPU if present, else PoCL; ``ZOOMCORR_DEVICE`` overrides).

    Notes
    -----
    Pixel (0, 0) is the centre of the top-left pixel; x right, y down.

    A Corrector may be shared between threads: calls are serialised by a
    lock. For frames in parallel, make one Corrector per thread (they may
    share a context; the built program is shared).

    Examples
    --------
    >>> corr = Corrector((576, 720, 3), np.uint8)                   # doctest: +SKIP
    >>> out = corr(frame, DivisionModel(-2.4e-7, 336.9, 316.5))      # doctest: +SKIP
    """

    def __init__(self, shape, dtype=np.uint8, fit="same", *, fill=0, context=None, queue=None):
        import pyopencl as cl

        self.height, self.width, self.channels, self.dtype = frame_layout(shape, dtype)
        if self.height * self.width * self.channels >= 2**31:
            raise InputError(f"frame {tuple(shape)} has {self.height * self.width * self.channels} values; "
                             "the kernel addresses a frame with 32-bit offsets, so at most 2**31 - 1")
        self.shape = tuple(int(s) for s in shape)
        if not (fit in ("same", "full", "crop") or isinstance(fit, Geometry)):
            raise InputError(f"fit must be 'same', 'full', 'crop' or a Geometry, got {fit!r}")
        self.fit = fit
        self.fill = fill_values(fill, self.channels, self.dtype)
        if context is None:
            context, default_queue = default_context()
            queue = queue or default_queue
        self.context = context
        self.queue = queue or cl.CommandQueue(context)
        cl_type, is_float, _ = PIXEL_TYPES[self.dtype]
        defines = {"PIXEL_T": cl_type, "CN": self.channels, "PIXEL_FLOAT": int(is_float)}
        defines.update(kernel_options(self.queue.device, self.dtype))
        self._item_pixels = defines["RUN"] * defines["RUNS"]
        self._local_size = LOCAL_SIZE[device_kind(self.queue.device)]
        self._build_info = None
        self.program = build_program(context, "undistort.cl", defines)
        # Kernel objects are kept: each `program.name` lookup makes a new one.
        self._k_frame = cl.Kernel(self.program, "undistort")
        self._k_frame.set_scalar_arg_dtypes(
            [None, np.int32, np.int32, np.int32, None, np.int32, np.int32, np.int32]
            + [np.float32] * 7 + [None])
        self._k_batch = cl.Kernel(self.program, "undistort_batch")
        self._k_batch.set_scalar_arg_dtypes(
            [None, np.int32, np.int32, np.int32, None, np.int32, np.int32, np.int32,
             np.int32, np.int32, None, None])
        self._fill4 = np.zeros(4, np.float32)
        self._fill4[:self.channels] = self.fill
        self._frame_elems = self.height * self.width * self.channels
        self._buffers = {}
        self._lock = threading.Lock()
        self._same = Geometry.same(self.width, self.height)
        # CPU devices (PoCL) share the host's memory: frames are used in place there
        dev = self.queue.device
        self._host_memory = bool(dev.type & cl.device_type.CPU) and os.environ.get("ZOOMCORR_ZERO_COPY", "1") != "0"

    # -- helpers -----------------------------------------------------------
    def _buffer(self, key, nbytes, flags):
        """A device buffer of at least ``nbytes``, reused between calls."""
        import pyopencl as cl

        buf = self._buffers.get(key)
        if buf is None or buf.size < nbytes:
            buf = cl.Buffer(self.context, flags, max(int(nbytes), 1))
            self._buffers[key] = buf
        return buf

    def build_info(self):
        """How the plan's program was built, as its preprocessor saw it.

        Returns
        -------
        dict
            ``gathers`` (bool: AVX-512 gathers in use), ``run`` (pixels per
            run) and ``runs`` (runs per work-item).
        """
        import pyopencl as cl

        if self._build_info is None:
            res = np.zeros(3, np.int32)
            buf = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, res.nbytes)
            cl.Kernel(self.program, "build_info")(self.queue, (1,), None, buf)
            cl.enqueue_copy(self.queue, res, buf)
            self._build_info = {"gathers": bool(res[0]), "run": int(res[1]), "runs": int(res[2])}
        return self._build_info

    def _wrap(self, frames, result):
        """Device buffers over the host arrays themselves (CPU devices share host memory)."""
        import pyopencl as cl

        mf = cl.mem_flags
        return (cl.Buffer(self.context, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=frames),
                cl.Buffer(self.context, mf.WRITE_ONLY | mf.USE_HOST_PTR, hostbuf=result))

    def _unwrap(self, src, dst, result):
        """Wait for the kernel; the map makes its writes visible in ``result`` (the rule for USE_HOST_PTR)."""
        import pyopencl as cl

        mapped, _ = cl.enqueue_map_buffer(self.queue, dst, cl.map_flags.READ, 0, result.shape,
                                          result.dtype, is_blocking=True)
        del mapped
        src.release()
        dst.release()

    def geometry(self, models):
        """The output :class:`Geometry` for one model or a batch of them."""
        if self.fit == "same":
            return self._same
        return resolve_geometry(self.fit, models, self.width, self.height)

    def output_shape(self, geometry):
        """Output array shape for ``geometry``: ``(H_out, W_out[, C])``."""
        return geometry.shape + self.shape[2:]

    def _check_model(self, model):
        if not isinstance(model, DivisionModel):
            raise InputError(f"model must be a DivisionModel, got {type(model).__name__}")
        return model.check_domain(self.width, self.height)

    def _check_frames(self, frames, lead=()):
        """Check a frame (or a stack, with ``lead`` leading dimensions) against the plan."""
        import pyopencl.array as cla

        want = tuple(lead) + self.shape
        on_device = isinstance(frames, cla.Array)
        if not on_device and not isinstance(frames, np.ndarray):
            raise InputError(f"frame must be a NumPy or pyopencl array, got {type(frames).__name__}")
        if frames.dtype != self.dtype or tuple(frames.shape) != want:
            raise InputError(
                f"frame must be {self.dtype} {want} (the Corrector's plan), got {describe(frames)}")
        if not frames.flags.c_contiguous:
            raise InputError(
                f"frame must be C-contiguous, got a strided {describe(frames)} view; "
                "pass np.ascontiguousarray(frame)")
        if on_device and frames.context != self.context:
            raise InputError("device frame lives in another OpenCL context than the Corrector")
        return on_device

    def _output(self, out, shape, on_device):
        import pyopencl.array as cla

        if out is None:
            return cla.empty(self.queue, shape, self.dtype) if on_device else np.empty(shape, self.dtype)
        kind = cla.Array if on_device else np.ndarray
        if not isinstance(out, kind) or out.dtype != self.dtype or tuple(out.shape) != shape \
                or not out.flags.c_contiguous:
            where = "pyopencl" if on_device else "NumPy"
            raise InputError(f"out must be a C-contiguous {where} array {self.dtype} {shape}, got {describe(out)}")
        return out

    def _global_size(self, geometry, n=None):
        lx, ly = self._local_size
        # each work-item writes self._item_pixels consecutive pixels of a row
        g = (_round_up(-(-geometry.width // self._item_pixels), lx), _round_up(geometry.height, ly))
        return (g + (n,), self._local_size + (1,)) if n is not None else (g, self._local_size)

    # -- correction ----------------------------------------------------------
    def __call__(self, frame, model, out=None):
        """Undistort one frame.

        Parameters
        ----------
        frame : ndarray or pyopencl.array.Array
            Shape and dtype of the plan, C-contiguous. A device array stays
            on the device: the result is then a device array too.
        model : DivisionModel
            This frame's parameters.
        out : ndarray or pyopencl.array.Array, optional
            Where to write the result (same kind as ``frame``).

        Returns
        -------
        ndarray or pyopencl.array.Array, shape ``(H_out, W_out[, C])``
        """
        import pyopencl as cl

        on_device = self._check_frames(frame)
        model = self._check_model(model)
        geometry = self.geometry(model)
        shape = self.output_shape(geometry)
        with self._lock:
            result = self._output(out, shape, on_device)
            zero_copy = not on_device and self._host_memory
            if on_device:
                src, dst = frame.data, result.data
            elif zero_copy:
                src, dst = self._wrap(frame, result)
            else:
                src = self._buffer("src", frame.nbytes, cl.mem_flags.READ_ONLY)
                cl.enqueue_copy(self.queue, src, frame, is_blocking=False)
                dst = self._buffer("dst", result.nbytes, cl.mem_flags.WRITE_ONLY)
            gsize, lsize = self._global_size(geometry)
            self._k_frame(self.queue, gsize, lsize,
                          src, self.width * self.channels, self.width, self.height,
                          dst, geometry.width * self.channels, geometry.width, geometry.height,
                          model.k1, model.xc, model.yc,
                          geometry.x0, geometry.y0, geometry.sx, geometry.sy, self._fill4)
            if zero_copy:
                self._unwrap(src, dst, result)
            elif not on_device:
                cl.enqueue_copy(self.queue, result, dst, is_blocking=True)
        return result

    def correct_batch(self, frames, models, out=None):
        """Undistort a stack of frames in one launch, each with its own parameters.

        Parameters
        ----------
        frames : ndarray or pyopencl.array.Array, shape (N, H, W[, C])
        models : sequence of N DivisionModel
        out : array, optional
            Where to write the result, shape (N, H_out, W_out[, C]).

        Returns
        -------
        ndarray or pyopencl.array.Array, shape (N, H_out, W_out[, C])
            One geometry serves the whole batch: with ``fit="full"`` the union
            of the frames' canvases, with ``"crop"`` the intersection.
        """
        import pyopencl as cl

        models = list(models)
        n = len(models)
        if n == 0:
            raise InputError("correct_batch needs at least one frame and one model")
        on_device = self._check_frames(frames, lead=(n,))
        models = [self._check_model(m) for m in models]
        geometry = self.geometry(models)
        shape = (n,) + self.output_shape(geometry)
        params = np.zeros((n, 8), np.float32)
        params[:, :3] = [(m.k1, m.xc, m.yc) for m in models]
        params[:, 3:7] = (geometry.x0, geometry.y0, geometry.sx, geometry.sy)
        with self._lock:
            result = self._output(out, shape, on_device)
            pbuf = self._buffer("params", params.nbytes, cl.mem_flags.READ_ONLY)
            cl.enqueue_copy(self.queue, pbuf, params, is_blocking=False)
            zero_copy = not on_device and self._host_memory
            if on_device:
                src, dst = frames.data, result.data
            elif zero_copy:
                src, dst = self._wrap(frames, result)
            else:
                src = self._buffer("src_batch", frames.nbytes, cl.mem_flags.READ_ONLY)
                cl.enqueue_copy(self.queue, src, frames, is_blocking=False)
                dst = self._buffer("dst_batch", result.nbytes, cl.mem_flags.WRITE_ONLY)
            gsize, lsize = self._global_size(geometry, n)
            out_elems = geometry.width * geometry.height * self.channels
            self._k_batch(self.queue, gsize, lsize,
                          src, self.width * self.channels, self.width, self.height,
                          dst, geometry.width * self.channels, geometry.width, geometry.height,
                          self._frame_elems, out_elems, pbuf, self._fill4)
            if zero_copy:
                self._unwrap(src, dst, result)
            elif not on_device:
                cl.enqueue_copy(self.queue, result, dst, is_blocking=True)
            else:
                # params is a host array copied without blocking: finish first.
                self.queue.finish()
        return result

    def __repr__(self):
        return (f"Corrector(shape={self.shape}, dtype={self.dtype}, fit={self.fit!r}, "
                f"device={self.queue.device.name.strip()!r})")
