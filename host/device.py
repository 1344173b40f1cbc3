"""OpenCL device choice and program building.

The device is a GPU when one is present, else a CPU device (PoCL). The
environment variable ``ZOOMCORR_DEVICE`` overrides the choice:

- ``gpu`` or ``cpu``: the first device of that type;
- ``P:D``: device D of platform P (indices as ``zoomcorr info`` lists them);
- any other text: the first device whose platform or device name contains it
  (case-insensitive), e.g. ``pocl`` or ``nvidia``.
"""

from __future__ import annotations

import functools
import os
import re
import sys
import tempfile
import threading
import warnings
from importlib import resources

from .errors import DeviceError, InputError, KernelBuildError

INSTALL_HINT = "install one with 'pip install pocl-binary-distribution' (CPU OpenCL)"


def _writable_dir(path):
    try:
        os.makedirs(path, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".zoomcorr-probe-")
        probe.close()
        return True
    except OSError:
        return False


def prepare_caches():
    """Make the kernel caches usable before OpenCL starts.

    PoCL keeps compiled kernels in POCL_CACHE_DIR (default ~/.cache/pocl) and
    finds no device at all when it cannot write there; pyopencl keeps built
    programs under the user's cache folder. When a default folder is not
    writable, PoCL's moves to the system's temp dir and pyopencl's cache is
    switched off; a POCL_CACHE_DIR that is set but not writable is refused
    (see :func:`list_devices`). Called when zoomcorr.host is imported.
    """
    if not os.environ.get("PYOPENCL_NO_CACHE"):
        try:
            import platformdirs
            if not _writable_dir(platformdirs.user_cache_dir("pyopencl", "pyopencl")):
                os.environ["PYOPENCL_NO_CACHE"] = "1"
        except ImportError:  # pragma: no cover - a pyopencl dependency
            pass
    if not os.environ.get("POCL_CACHE_DIR"):
        default = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "pocl")
        if not _writable_dir(default):
            os.environ["POCL_CACHE_DIR"] = os.path.join(tempfile.gettempdir(), f"zoomcorr-pocl-cache-{os.getuid()}")


def _check_kernel_cache():
    """A POCL_CACHE_DIR that is set but not writable: say so (PoCL would only find no device)."""
    given = os.environ.get("POCL_CACHE_DIR")
    if given:
        if not _writable_dir(given):
            raise DeviceError(f"the kernel cache folder POCL_CACHE_DIR={given!r} is not writable; "
                              "set POCL_CACHE_DIR to a writable folder")


def _cl():
    try:
        import pyopencl as cl
    except ImportError as exc:  # pragma: no cover - pyopencl is a dependency
        raise DeviceError(f"pyopencl is not importable ({exc}); install it with 'pip install pyopencl'") from None
    return cl


def list_devices():
    """Every OpenCL device as ``(platform index, device index, platform, device)``."""
    cl = _cl()
    _check_kernel_cache()
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    out = []
    for pi, p in enumerate(platforms):
        try:
            devices = p.get_devices()
        except cl.Error:
            continue
        out.extend((pi, di, p, d) for di, d in enumerate(devices))
    return out


def choose_device(spec=None):
    """The OpenCL device to use.

    Parameters
    ----------
    spec : str, optional
        As ``ZOOMCORR_DEVICE`` (see the module's docstring); defaults to that
        variable, then to a GPU if present, else the first device.

    Returns
    -------
    pyopencl.Device
    """
    cl = _cl()
    spec = spec if spec is not None else os.environ.get("ZOOMCORR_DEVICE", "")
    spec = spec.strip()
    devices = list_devices()
    if not devices:
        raise DeviceError(f"no OpenCL platform or device found; {INSTALL_HINT}")
    if not spec:
        gpus = [d for _, _, _, d in devices if d.type & cl.device_type.GPU]
        return gpus[0] if gpus else devices[0][3]
    if spec.lower() in ("gpu", "cpu"):
        want = cl.device_type.GPU if spec.lower() == "gpu" else cl.device_type.CPU
        found = [d for _, _, _, d in devices if d.type & want]
    elif re.fullmatch(r"\d+:\d+", spec):
        pi, di = (int(v) for v in spec.split(":"))
        found = [d for p_, d_, _, d in devices if (p_, d_) == (pi, di)]
    else:
        found = [d for _, _, p, d in devices
                 if spec.lower() in p.name.lower() or spec.lower() in d.name.lower()]
    if not found:
        names = ", ".join(f"{pi}:{di} {d.name.strip()}" for pi, di, _, d in devices)
        raise DeviceError(f"ZOOMCORR_DEVICE={spec!r} matches no OpenCL device; have: {names}")
    return found[0]


_default_lock = threading.Lock()
_default = {}


def device_kind(device):
    """``"cpu"`` for CPU devices (PoCL), ``"other"`` for the rest (GPUs).

    The kernels' build options (vector widths, gathers, how the search
    counts votes) are chosen per kind.
    """
    cl = _cl()
    return "cpu" if device.type & cl.device_type.CPU else "other"


def default_context():
    """A context and queue on :func:`choose_device`'s device, made once per process.

    Returns
    -------
    (pyopencl.Context, pyopencl.CommandQueue)
    """
    with _default_lock:
        if "ctx" not in _default:
            cl = _cl()
            dev = choose_device()
            ctx = cl.Context([dev])
            _default["ctx"] = (ctx, cl.CommandQueue(ctx))
        return _default["ctx"]


_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$', re.M)


@functools.lru_cache(maxsize=None)
def kernel_source(name):
    """The text of ``kernels/<name>`` with its ``#include "..."`` lines resolved.

    Headers are inlined from the same package folder, so building needs no
    ``-I`` path (which breaks on folders with spaces).
    """
    folder = resources.files("zoomcorr.kernels")
    try:
        text = folder.joinpath(name).read_text()
    except FileNotFoundError:
        raise InputError(f"no kernel source named {name!r} in zoomcorr.kernels") from None
    return _INCLUDE.sub(lambda m: kernel_source(m.group(1)), text)


_programs_lock = threading.Lock()
_programs = {}
_logs = {}


def build_logs():
    """The kernel compiler's output of every program built in this process, by (source, options).

    Never printed: a user's stderr is theirs. ``zoomcorr --debug`` (or
    ``ZOOMCORR_DEBUG=1``) prints each non-empty log as its program is built,
    and a failed build raises :class:`KernelBuildError` with its log.
    """
    return {k[1:]: v for k, v in _logs.items()}


def _compiler_log(prg):
    import pyopencl as cl

    out = []
    for dev in prg.get_info(cl.program_info.DEVICES):
        try:
            text = prg.get_build_info(dev, cl.program_build_info.LOG)
        except cl.Error:
            continue
        if text and text.strip():
            out.append(text.strip())
    return "\n".join(out)


def build_program(ctx, name, defines):
    """Build ``kernels/<name>`` with ``-D`` options, once per (context, source, options).

    Parameters
    ----------
    ctx : pyopencl.Context
    name : str
        File name in ``kernels/``, e.g. ``"undistort.cl"``.
    defines : dict
        Macro name -> value, passed as ``-D NAME=VALUE``.

    Raises
    ------
    KernelBuildError
        With the build options and the compiler's log.
    """
    cl = _cl()
    options = tuple(f"-D{k}={v}" for k, v in sorted(defines.items()))
    key = (ctx.int_ptr, name, options)
    with _programs_lock:
        prg = _programs.get(key)
        if prg is None:
            try:
                with warnings.catch_warnings():
                    # pyopencl turns any compiler output into a warning on stderr; it is kept instead
                    warnings.simplefilter("ignore", cl.CompilerWarning)
                    prg = cl.Program(ctx, kernel_source(name)).build(options=list(options))
            except cl.Error as exc:
                log = str(exc).strip()
                raise KernelBuildError(
                    f"building {name} with options {' '.join(options)} failed:\n{log}") from None
            _logs[key] = log = _compiler_log(prg)
            if log and os.environ.get("ZOOMCORR_DEBUG"):
                print(f"zoomcorr: debug: the compiler's output for {name} {' '.join(options)}:\n{log}",
                      file=sys.stderr)
            _programs[key] = prg
        return prg
