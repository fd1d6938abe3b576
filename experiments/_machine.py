"""The host a benchmark ran on, for its JSON's ``machine`` record (no jaxray import: the
subprocess-driving benchmarks use it without starting JAX)."""

from __future__ import annotations

import os
import platform


def cpu_info() -> dict:
    """CPU model, the vector ISA extensions that matter here, and the core count. Ratios to a peer
    depend on the host (Mitsuba's LLVM backend gains far more from AVX-512 than XLA's CPU code
    does), so results from different hosts are compared only with this in view."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:
        pass
    isa = [x for x in ("avx2", "fma", "avx512f", "avx512bw", "avx512vl") if x in flags]
    # logical CPUs of the host, and those this process may run on (taskset)
    return {"cpu_model": model, "cpu_isa": isa, "cpu_count": os.cpu_count(),
            "cpu_affinity": len(os.sched_getaffinity(0))}
