"""transcg.cpu: capability detection, precision resolution, and that an ISA restriction is seen."""

import json
import os
import subprocess
import sys

import pytest

from transcg.cpu import UnsupportedPrecisionError, cpu_features, resolve_cpu_precision, resolve_precision


def test_features_are_consistent_and_cached():
    f = cpu_features()
    assert f is cpu_features()
    assert not f.bf16_native or f.bf16  # native bf16 implies oneDNN runs it
    assert not f.amx or "amx_bf16" in f.flags
    assert resolve_cpu_precision("auto") == ("bf16" if f.bf16_native else "fp32")
    assert resolve_cpu_precision("fp32") == "fp32"
    assert set(f.to_dict()) >= {"cpu_capability", "bf16", "amx"}


def test_unknown_precision_is_rejected():
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("fp16", "cpu")


def test_bf16_on_an_avx2_cpu_names_what_is_missing(without_fast_cpu_paths):
    assert resolve_cpu_precision("auto") == "fp32"
    with pytest.raises(UnsupportedPrecisionError, match="ONEDNN_MAX_CPU_ISA=AVX2"):
        resolve_cpu_precision("bf16")


def test_avx2_restriction_is_detected_in_a_fresh_process():
    """Under the restriction CI uses for the no-AVX-512 pass, bf16 is off and auto means fp32."""
    env = dict(os.environ, ONEDNN_MAX_CPU_ISA="AVX2", ATEN_CPU_CAPABILITY="avx2")
    code = ("import json; from transcg.cpu import cpu_features, resolve_cpu_precision; "
            "print(json.dumps({**cpu_features().to_dict(), 'auto': resolve_cpu_precision('auto')}))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert found["bf16"] is False and found["amx"] is False and found["auto"] == "fp32"
    assert found["cpu_capability"] in ("AVX2", "DEFAULT")
