"""Test set-up: every test runs on Warp's CPU device unless GIMWARP_TEST_DEVICE names another."""

import os

import pytest
import warp as wp

wp.config.quiet = True


@pytest.fixture(scope="session")
def device() -> str:
    """The Warp device the tests run on ("cpu" by default; "cuda:0" on a GPU machine)."""
    return os.environ.get("GIMWARP_TEST_DEVICE", "cpu")
