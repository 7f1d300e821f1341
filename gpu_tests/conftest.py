"""Tests that need a CUDA device (graph capture). They fail, not skip, without one:
run them on the GPU machine with `python -m pytest gpu_tests` (CI runs tests/ on the CPU)."""

import pytest
import warp as wp

wp.config.quiet = True


@pytest.fixture(scope="session")
def device() -> str:
    """The CUDA device under test."""
    if not wp.is_cuda_available():
        raise RuntimeError("gpu_tests need a CUDA device; run them on the GPU machine")
    return "cuda:0"
