"""What this machine offers zoomcorr, as ``zoomcorr info`` prints it: devices, backends, CPU, kernel."""

from __future__ import annotations

import numpy as np


def system_report():
    """Lines: the OpenCL platforms and devices, the Vulkan adapters, the backend "auto" chooses, the CPU
    and its vector ISA, the CPU kernel's shape and where it came from, and what a Corrector runs on."""
    import pyopencl as cl

    from . import __version__
    from .host.backends import choose_backend
    from .host.backends.vulkan import probe_adapters
    from .host.corrector import Corrector
    from .host.cpu import cpu_line
    from .host.device import choose_device, list_devices
    from .host.tuner import cache_path, tuned_entry

    lines = [f"zoomcorr {__version__}, pyopencl {cl.VERSION_TEXT}, numpy {np.__version__}"]
    last = None
    for pi, di, p, d in list_devices():
        if pi != last:
            lines.append(f"platform {pi}: {p.name.strip()} ({p.version.strip()})")
            last = pi
        lines.append(f"  device {pi}:{di}: {d.name.strip()} [{cl.device_type.to_string(d.type)}] "
                     f"{d.max_compute_units} compute units, {d.global_mem_size // 2**20} MiB, "
                     f"driver {d.driver_version.strip()}")
    lines.append(f"chosen: {choose_device().name.strip()} (set ZOOMCORR_DEVICE to override)")
    found = probe_adapters()
    lines += [f"Vulkan adapter {i}: {a['name']} [{a['type']}, {a['backend']}] driver {a['driver']}"
              for i, a in enumerate(found)]
    if not found:
        lines.append("no Vulkan adapter (the Vulkan backend needs wgpu and a driver, e.g. mesa-vulkan-drivers)")
    lines.append(f"backend auto would choose: {choose_backend('auto')} "
                 "(ZOOMCORR_BACKEND=opencl|vulkan|numpy|auto overrides)")
    lines.append(f"CPU: {cpu_line()}")
    corr = Corrector((16, 16, 3), np.uint8, backend="opencl")
    info = corr.build_info()
    source = ("kept by the tuner" if tuned_entry(corr.queue.device, np.uint8, 3)
              else "the device's default; `zoomcorr tune` times the others")
    lines.append(f"corrector on it (uint8 BGR): {corr.config.describe()} ({source}); vector gathers "
                 f"{'in use' if info['gathers'] else 'not in use'}; the kernel compiler targets "
                 f"{' '.join(info['isa']) or 'no vector ISA it reports'} (ZOOMCORR_GATHER=0 turns gathers off, "
                 f"ZOOMCORR_KERNEL=portable|tuned picks the kernel)")
    lines.append(f"tuning cache: {cache_path()} (ZOOMCORR_CACHE_DIR overrides)")
    chosen = Corrector((16, 16, 3), np.uint8)
    lines.append(f"a Corrector here runs: {chosen.describe()} (backend {chosen.backend})")
    return lines
