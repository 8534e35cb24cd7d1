"""Choosing the Mitsuba 3 variant at run time.

``llvm_ad_rgb`` is about 3× faster than ``scalar_rgb`` but needs a working LLVM (Debian's
``libllvm19``; LLVM 15/16 crash the process on the first render), so the choice is made once per
process and logged.

``TRANSCG_LLVM_TARGET`` (``cpu[:vector_width[:features]]``, e.g. ``haswell:8:+avx2,+fma``) makes Dr.Jit's LLVM backend compile for
that CPU and vector width instead of the host's, so that ``make test-avx2`` renders on a Xeon with
the AVX2 kernels an AMD EPYC runs (docs/cpu.md#the-generator-on-every-cpu).
"""

from __future__ import annotations

import ctypes.util
import logging
import os

log = logging.getLogger(__name__)

_PREFERRED = ("llvm_ad_rgb", "scalar_rgb")
#: Dr.Jit 1.5's ``jit_llvm_set_target(cpu, features, vector_width)`` in libdrjit-core (C++ linkage;
#: not bound in Python). drjit is pinned, so the mangled name is stable.
_SET_TARGET = "_Z19jit_llvm_set_targetPKcS0_j"
_chosen: str | None = None


def _llvm_ok() -> bool:
    """Whether a libLLVM of version 19 or newer can be found for Dr.Jit's LLVM backend."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return True
    for major in range(30, 18, -1):
        if ctypes.util.find_library(f"LLVM-{major}") or os.path.exists(f"/usr/lib/llvm-{major}/lib/libLLVM.so.1"):
            return True
    return False


def ensure_variant(preferred: str | None = None):
    """Select the Mitsuba variant once per process and return the ``mitsuba`` module.

    Args:
        preferred: force a variant (e.g. ``"scalar_rgb"``); by default the environment variable
            ``TRANSCG_MI_VARIANT`` or else ``llvm_ad_rgb`` when LLVM ≥ 19 is present, else
            ``scalar_rgb``.
    """
    global _chosen
    import mitsuba as mi

    want = preferred or os.environ.get("TRANSCG_MI_VARIANT")
    if _chosen is not None and (want is None or want == _chosen):
        return mi
    if want is None:
        want = _PREFERRED[0] if _llvm_ok() else _PREFERRED[1]
    if want not in mi.variants():
        raise RuntimeError(f"Mitsuba variant {want!r} is not available; this build has {mi.variants()}")
    mi.set_variant(want)
    if want.startswith("llvm") and os.environ.get("TRANSCG_LLVM_TARGET"):
        set_llvm_target(os.environ["TRANSCG_LLVM_TARGET"])
    if _chosen != want:
        log.info("Mitsuba variant: %s", want)
    _chosen = want
    return mi


def set_llvm_target(spec: str) -> None:
    """Make Dr.Jit's LLVM backend compile for ``spec`` = ``"cpu[:vector_width[:features]]"`` from
    now on: an LLVM CPU name such as ``haswell``, the SIMD width (default 8, a power of two) and
    LLVM feature flags (``+avx2,+fma``; Dr.Jit picks some intrinsics by them, none if omitted).

    Raises ValueError for a malformed ``spec``, RuntimeError if this drjit lacks the entry point.
    """
    import drjit as dr

    cpu, _, rest = spec.partition(":")
    width, _, features = rest.partition(":")
    width = width or "8"
    if not cpu or not width.isdigit() or int(width) < 1 or int(width) & (int(width) - 1):
        raise ValueError(f"TRANSCG_LLVM_TARGET must be 'cpu[:width[:features]]' with the width a power of two, "
                         f"got {spec!r}")
    try:
        fn = getattr(ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so")), _SET_TARGET)
    except (OSError, AttributeError) as err:
        raise RuntimeError(f"this drjit {dr.__version__} has no jit_llvm_set_target ({err}); "
                           "unset TRANSCG_LLVM_TARGET") from None
    fn.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    fn(cpu.encode(), features.encode() or None, int(width))
    log.info("Dr.Jit LLVM target: %s, vector width %s, features %s", cpu, width, features or "none")


def current_variant() -> str | None:
    """The variant chosen by :func:`ensure_variant`, or ``None`` before the first call."""
    return _chosen
