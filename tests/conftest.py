"""Fixtures shared across test modules."""

import pytest
import torch

from transcg.cpu import cpu_features


@pytest.fixture(scope="session", autouse=True)
def int8_cache_in_a_temp_folder(tmp_path_factory):
    """int8 calibrations of weights without a writable folder go to ``$TRANSCG_CACHE_DIR``: a test
    run keeps them in its own temp folder, never in the user's ``~/.cache`` (transcg.int8)."""
    import os

    from transcg.int8 import CACHE_ENV

    before = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = str(tmp_path_factory.mktemp("int8-cache"))
    yield
    if before is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = before


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny tensors gain nothing from 2 threads, and on a loaded 2-core machine they lose a lot."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


#: Marks a test of a bf16 fast path: it runs where oneDNN has bf16 and is skipped (with the reason
#: the CPU gives) where it has not; the fp32 fallback of the same code is tested everywhere.
requires_bf16 = pytest.mark.skipif(not cpu_features().bf16, reason=cpu_features().missing_bf16() or "no bf16")


@pytest.fixture
def without_fast_cpu_paths(monkeypatch):
    """Make :mod:`transcg.cpu` report an AVX2-class CPU with no bf16, no fused oneDNN ops, no NNPACK and no int8."""
    import dataclasses

    from transcg import cpu

    real = cpu.cpu_features()
    plain = dataclasses.replace(real, bf16=False, bf16_native=False, fused_fp32=False, onednn_isa="AVX2",
                                nnpack=False, winograd_faster=False, int8=False,
                                int8_missing="no int8 here (test)")
    monkeypatch.setattr(cpu, "cpu_features", lambda: plain)
    return plain
