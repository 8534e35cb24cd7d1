"""The one place that knows this CPU: which fast paths are safe and fast here.

Machines of this project's kind have been Intel Xeons with AVX-512 and AMX and AMD EPYCs with AVX2
only. oneDNN refuses bf16 convolutions and inner products on the latter ("could not create a
primitive descriptor"), and where bf16 exists without native bf16 instructions (AVX-512 BW only) it
is emulated and slower than fp32. So every fast path in ``transcg`` and ``grasping`` asks
:func:`cpu_features` instead of assuming:

- ``bf16``: oneDNN runs bf16 convolutions and Linear (probed with a tiny op of each);
- ``bf16_native``: and the CPU does bf16 arithmetic in hardware (AMX tiles or AVX512_BF16), so a
  bf16 path is actually faster; this is what ``precision="auto"`` needs;
- ``fused_fp32``: oneDNN's fused conv/linear + ReLU ops run in fp32 (probed);
- ``nnpack``: PyTorch has NNPACK and NNPACK supports this CPU (initialised);
  ``winograd_faster``: and oneDNN has no AVX-512 here, so NNPACK's AVX2 Winograd convolutions beat
  oneDNN's direct ones (measured with ``scripts/bench_dfnet.py``; with AVX-512 oneDNN has twice the
  vector width and NNPACK none of it). :func:`resolve_conv_path` turns both into DFNet's path;
- ``int8``: torch's FX quantisation and its oneDNN quantized engine run an int8 convolution here
  (probed): DFNet's int8 path (:mod:`transcg.int8`), the fastest within 1 % of fp32 on every CPU
  measured, AMX included.

The answers are computed once per process. ``ONEDNN_MAX_CPU_ISA`` and ``ATEN_CPU_CAPABILITY``
restrict a bigger CPU to a smaller instruction set (CI uses ``AVX2`` to test the fallbacks on a
Xeon); both are honoured because the probes run through the restricted libraries.
"""

from __future__ import annotations

import functools
import importlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

#: oneDNN ISA names (``ONEDNN_MAX_CPU_ISA``) at or above which bf16 runs in hardware.
_ONEDNN_NATIVE_BF16_ISAS = ("ALL", "AVX512_CORE_BF16", "AVX512_CORE_FP16", "AVX512_CORE_AMX",
                            "AVX512_CORE_AMX_FP16", "AVX10_1_512", "AVX10_1_512_AMX", "AVX10_1_512_AMX_FP16",
                            "AVX10_2_512", "AVX10_2_512_AMX_2")


#: oneDNN ISA names (``ONEDNN_MAX_CPU_ISA``) that keep it below AVX-512.
_ONEDNN_BELOW_AVX512_ISAS = ("SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2")

#: Precision names every fast path accepts.
PRECISIONS = ("auto", "fp32", "bf16")
#: Convolution-network (DFNet) inference paths: bf16 oneDNN, int8 oneDNN (:mod:`transcg.int8`), fp32
#: with NNPACK's Winograd 3×3 convolutions (:mod:`transcg.winograd`), fp32 oneDNN. ``resolve_conv_path``
#: also accepts "int8" and "winograd" as precisions.
CONV_PATHS = ("bf16", "int8", "winograd", "fp32")


def _masks_bf16(onednn_isa: str) -> bool:
    """Whether a ``ONEDNN_MAX_CPU_ISA`` value ("" = unset) keeps oneDNN below hardware bf16."""
    return bool(onednn_isa) and onednn_isa.upper() not in _ONEDNN_NATIVE_BF16_ISAS


class UnsupportedPrecisionError(RuntimeError):
    """A precision was asked for explicitly that this CPU cannot run."""


@dataclass(frozen=True)
class CpuFeatures:
    """What this process's CPU (as restricted by the environment) can run.

    Attributes:
        capability: ATen's vector ISA, ``torch.backends.cpu.get_cpu_capability()`` ("AVX512",
            "AVX2", "DEFAULT", ...).
        flags: the relevant /proc/cpuinfo flags found (avx2, avx512f, avx512_bf16, amx_bf16, ...).
        onednn_isa: the value of ``ONEDNN_MAX_CPU_ISA`` ("" when unset).
        bf16: oneDNN bf16 convolution and Linear both run (probe).
        bf16_native: ``bf16`` and hardware bf16 (AMX or AVX512_BF16) not masked by the environment.
        fused_fp32: oneDNN fused conv+ReLU and Linear+ReLU run in fp32 (probe).
        nnpack: PyTorch has NNPACK and it initialises on this CPU (AVX2 + FMA).
        winograd_faster: ``nnpack`` and oneDNN limited to AVX2 or less (CPU or environment).
        int8: torch's FX quantisation and its "onednn" quantized engine run an int8 conv (probe).
        int8_missing: why ``int8`` is False ("" when it is True).
    """

    capability: str
    flags: tuple[str, ...]
    onednn_isa: str
    bf16: bool
    bf16_native: bool
    fused_fp32: bool
    nnpack: bool = False
    winograd_faster: bool = False
    int8: bool = False
    int8_missing: str = ""

    @property
    def amx(self) -> bool:
        return "amx_bf16" in self.flags and self.bf16_native

    def missing_bf16(self) -> str:
        """Human-readable reason why bf16 is unavailable ("" if it is available natively)."""
        if self.bf16_native:
            return ""
        if _masks_bf16(self.onednn_isa):
            return f"ONEDNN_MAX_CPU_ISA={self.onednn_isa} masks the CPU's bf16 instructions"
        if self.bf16:
            return ("this CPU has no AMX (amx_bf16) or AVX512_BF16 instructions; oneDNN would only "
                    "emulate bf16, slower than fp32")
        return ("this CPU lacks the instruction sets oneDNN needs for bf16 convolutions and matrix "
                "multiplies (AMX amx_bf16, AVX512_BF16, or at least AVX-512 BW/VL/DQ or AVX-NE-CONVERT); "
                f"found: {', '.join(self.flags) or 'none of them'}")

    def to_dict(self) -> dict:
        """JSON-ready summary (benches print it)."""
        return {"cpu_capability": self.capability, "bf16": self.bf16, "bf16_native": self.bf16_native,
                "amx": self.amx, "fused_fp32": self.fused_fp32, "nnpack": self.nnpack,
                "winograd_faster": self.winograd_faster, "int8": self.int8, "onednn_max_cpu_isa": self.onednn_isa}


_FLAGS_OF_INTEREST = ("avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512_bf16",
                      "avx_ne_convert", "amx_tile", "amx_bf16")


def _cpuinfo_flags() -> tuple[str, ...]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    present = set(line.split(":", 1)[-1].split())
    return tuple(f for f in _FLAGS_OF_INTEREST if f in present)


def _probe(fn) -> bool:
    try:
        with torch.inference_mode():
            fn()
        return True
    except (RuntimeError, NotImplementedError):
        return False


def _bf16_ops() -> None:
    x = torch.ones(1, 4, 6, 6, dtype=torch.bfloat16)
    torch.nn.functional.conv2d(x, torch.ones(4, 4, 3, 3, dtype=torch.bfloat16), padding=1)
    a = torch.ones(5, 8, dtype=torch.bfloat16)
    w, b = torch.ones(4, 8, dtype=torch.bfloat16), torch.zeros(4, dtype=torch.bfloat16)
    torch.nn.functional.linear(a, w, b)
    if hasattr(torch.ops.mkldnn, "_linear_pointwise"):
        torch.ops.mkldnn._linear_pointwise(a, w, b, "relu", [], "")


def _fused_fp32_ops() -> None:
    if not torch.backends.mkldnn.is_available():
        raise RuntimeError("no oneDNN")
    x = torch.ones(1, 4, 6, 6)
    torch.ops.mkldnn._convolution_pointwise(x, torch.ones(4, 4, 3, 3), torch.zeros(4), [1, 1], [1, 1], [1, 1], 1,
                                            "relu", [], "")
    torch.ops.mkldnn._linear_pointwise(torch.ones(5, 8), torch.ones(4, 8), torch.zeros(4), "relu", [], "")


def _nnpack_conv() -> None:
    # nnp_initialize checks the CPU (NNPACK's x86 kernels need AVX2 and FMA). No convolution is run:
    # PyTorch sizes NNPACK's thread pool once, at the first one, from torch.get_num_threads(), and a
    # probe at the wrong moment would fix it (transcg.winograd's tests check the results instead).
    if not torch.backends.nnpack.is_available():
        raise RuntimeError("PyTorch was built without NNPACK, or NNPACK does not support this CPU")


def _int8_conv() -> str:
    """"" if torch's FX quantisation and oneDNN int8 convolution run here, else what is missing."""
    engines = torch.backends.quantized.supported_engines
    if "onednn" not in engines:
        return f"PyTorch has no oneDNN quantized engine here (engines: {', '.join(engines)})"
    before = torch.backends.quantized.engine
    try:
        importlib.import_module("torch.ao.quantization.quantize_fx")  # the int8 path is built with it
        from torch.ao.nn.quantized import Conv2d

        torch.backends.quantized.engine = "onednn"
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter("ignore")  # torch.ao announces its deprecation
            conv = Conv2d(4, 4, 3, padding=1)  # packs its int8 weights for oneDNN
            conv(torch.quantize_per_tensor(torch.ones(1, 4, 6, 6), 0.1, 0, torch.quint8))
        return ""
    except (ImportError, RuntimeError, NotImplementedError) as err:
        return f"oneDNN int8 convolution failed here: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
    finally:
        torch.backends.quantized.engine = before


def _onednn_has_avx512(flags: tuple[str, ...], onednn_isa: str) -> bool:
    return "avx512f" in flags and onednn_isa.upper() not in _ONEDNN_BELOW_AVX512_ISAS


@functools.cache
def cpu_features() -> CpuFeatures:
    """This process's :class:`CpuFeatures` (probed once, then cached)."""
    flags = _cpuinfo_flags()
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", os.environ.get("DNNL_MAX_CPU_ISA", "")).strip()
    bf16 = _probe(_bf16_ops)
    hardware = "amx_bf16" in flags or "avx512_bf16" in flags
    aten = torch.backends.cpu.get_cpu_capability()
    nnpack = _probe(_nnpack_conv)
    int8_missing = _int8_conv()
    return CpuFeatures(capability=aten, flags=flags, onednn_isa=isa, bf16=bf16,
                       bf16_native=bf16 and hardware and not _masks_bf16(isa) and aten != "DEFAULT",
                       fused_fp32=_probe(_fused_fp32_ops), nnpack=nnpack,
                       winograd_faster=nnpack and not _onednn_has_avx512(flags, isa),
                       int8=not int8_missing, int8_missing=int8_missing)


def fused_ops_run(dtype: torch.dtype) -> bool:
    """True when oneDNN's fused conv/linear + ReLU ops run here for tensors of ``dtype``."""
    features = cpu_features()
    if dtype == torch.float32:
        return features.fused_fp32
    return dtype == torch.bfloat16 and features.bf16 and features.fused_fp32


def resolve_cpu_precision(precision: str) -> str:
    """``"auto"`` -> "bf16" where bf16 is native here, else "fp32"; "fp32" stays; "bf16" is checked.

    Raises:
        ValueError: an unknown precision name.
        UnsupportedPrecisionError: "bf16" asked for on a CPU whose oneDNN cannot run it. Where it
            runs only emulated (no AMX/AVX512_BF16) it is allowed with a warning: it is slower.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    features = cpu_features()
    if precision == "auto":
        return "bf16" if features.bf16_native else "fp32"
    if precision == "bf16" and not features.bf16:
        raise UnsupportedPrecisionError(f"precision='bf16' is not available on this CPU: {features.missing_bf16()}. "
                                        f"Use precision='auto' or 'fp32'.")
    if precision == "bf16" and not features.bf16_native:
        warnings.warn(f"precision='bf16' runs emulated here ({features.missing_bf16()})", RuntimeWarning, stacklevel=2)
    return precision


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """:func:`resolve_cpu_precision` on a CPU; on CUDA "auto" is bf16 from compute capability 8."""
    device = torch.device(device)
    if device.type != "cuda":
        return resolve_cpu_precision(precision)
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    return "bf16" if torch.cuda.get_device_capability(device)[0] >= 8 else "fp32"


def resolve_conv_path(precision: str, device: str | torch.device = "cpu", compile: bool = False,
                      int8_calibrated: bool = True) -> str:
    """The DFNet inference path (one of :data:`CONV_PATHS`) for ``precision`` on ``device``.

    ``precision`` is one of :data:`PRECISIONS`, ``"int8"`` or ``"winograd"``. On a CPU ``"auto"`` is
    the fastest path whose metrics stay within 1 % of fp32: "int8" where oneDNN int8 runs and the
    weights have an int8 calibration (``int8_calibrated``; :func:`transcg.int8.find_calibration`),
    else "bf16" where bf16 is native, else "winograd" where NNPACK beats oneDNN (AVX2-only CPUs),
    else "fp32". ``"fp32"`` is the direct-convolution reference. ``compile``: the network is
    for ``torch.compile``, which traces neither NNPACK nor the quantized graph, so "auto" picks
    neither int8 nor winograd.

    Raises:
        ValueError: an unknown precision name, or "int8"/"winograd" with ``compile``.
        UnsupportedPrecisionError: "bf16", "int8" or "winograd" asked for where it cannot run.
    """
    device = torch.device(device)
    if precision in ("winograd", "int8") and compile:
        raise ValueError(f"precision={precision!r} runs kernels that torch.compile does not trace; "
                         "use compile=False or precision='fp32'")
    if precision == "winograd":
        features = cpu_features()
        if device.type != "cpu" or not features.nnpack:
            raise UnsupportedPrecisionError(
                f"precision='winograd' needs PyTorch's NNPACK on a CPU (device {device}, NNPACK runs here: "
                f"{features.nnpack}). Use precision='auto' or 'fp32'.")
        return "winograd"
    if precision == "int8":
        features = cpu_features()
        if device.type != "cpu" or not features.int8:
            raise UnsupportedPrecisionError(
                f"precision='int8' needs torch's oneDNN int8 convolutions on a CPU (device {device}"
                f"{'; ' + features.int8_missing if features.int8_missing else ''}). Use precision='auto' or 'fp32'.")
        return "int8"
    # int8 was measured faster than bf16 on AMX too (36.9 against 47.6 ms at 2 spinning threads,
    # docs/cpu.md#figures), so with a calibration it comes first on every CPU where it runs
    if precision == "auto" and device.type == "cpu" and not compile and int8_calibrated and cpu_features().int8:
        return "int8"
    resolved = resolve_precision(precision, device)
    if precision != "auto" or resolved != "fp32" or device.type != "cpu" or compile:
        return resolved
    return "winograd" if cpu_features().winograd_faster else "fp32"


def omp_wait_policy() -> str:
    """This process's ``OMP_WAIT_POLICY`` as libgomp read it when torch loaded ("unset": libgomp's
    default, spin a while then sleep). Benchmarks print it: at 2 threads it moves DFNet's time by
    2-3x (ACTIVE is fastest on an idle machine, PASSIVE on a busy one, see docs/cpu.md)."""
    return os.environ.get("OMP_WAIT_POLICY", "unset")
