"""Peer renderers for benchmarks. Mitsuba 3's LLVM backend needs LLVM 17+ (LLVM 14-16 crash it);
on Debian that is ``libllvm19``, found through ``DRJIT_LIBLLVM_PATH``."""

from __future__ import annotations

import glob
import os


def import_mitsuba(variant: str = "llvm_ad_rgb"):
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        found = sorted(glob.glob("/usr/lib/*/libLLVM-19.so*") + glob.glob("/usr/lib/llvm-19/lib/libLLVM*.so*"))
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = found[0]
    try:
        import mitsuba as mi
    except ImportError as e:
        raise SystemExit(f"mitsuba is not installed ({e}); pip install -e '.[peers]'") from None
    mi.set_variant(variant)
    return mi
