"""What the CPU is: its model and vector ISA, for ``zoomcorr info`` and every benchmark's record.

Figures on a CPU device depend on its vector ISA (AVX-512, AVX2, SSE, NEON)
more than on anything else, so each one is recorded beside it.
"""

from __future__ import annotations

import functools
import platform

#: ISA names, widest first, and the /proc/cpuinfo flags that make each.
_ISAS = (("avx512", ("avx512f", "avx512bw")), ("avx2", ("avx2", "fma")), ("avx", ("avx",)),
         ("sse4.2", ("sse4_2",)), ("neon", ("asimd",)), ("neon", ("neon",)))
_SHOWN_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512vbmi", "asimd", "neon")


@functools.lru_cache(maxsize=1)
def cpu_summary():
    """``{"model", "isa", "flags", "machine", "family"}``: the CPU's name, widest vector ISA, its
    relevant flags and, on x86, ``"family F model M"`` (a virtual machine may name an AMD EPYC of any
    generation alike: family 23 model 1 is a Zen 1, family 25 a Zen 3 or 4), else "".

    From ``/proc/cpuinfo`` on Linux; elsewhere the model is
    ``platform.processor()`` and the ISA ``unknown``.
    """
    model, flags, ids = "", set(), {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key in ("model name", "hardware", "cpu model") and not model:
                    model = value.strip()
                elif key in ("flags", "features") and not flags:
                    flags = set(value.split())
                elif key in ("cpu family", "model") and key not in ids:
                    ids[key] = value.strip()
    except OSError:
        pass
    isa = next((name for name, need in _ISAS if flags and all(f in flags for f in need)), "unknown")
    family = f"family {ids['cpu family']} model {ids['model']}" if len(ids) == 2 else ""
    return {"model": model or platform.processor() or platform.machine(), "isa": isa,
            "flags": [f for f in _SHOWN_FLAGS if f in flags], "machine": platform.machine(), "family": family}


def cpu_line():
    """One line: ``AMD EPYC (x86_64, family 23 model 1), vector ISA avx2 [sse4_2 avx avx2 fma]``."""
    c = cpu_summary()
    where = ", ".join(v for v in (c["machine"], c["family"]) if v)
    return f"{c['model']} ({where}), vector ISA {c['isa']} [{' '.join(c['flags'])}]"
