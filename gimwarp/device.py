"""The Warp device a command runs on, checked before any work (terrain, model, checkpoints)."""

from __future__ import annotations

import warp as wp


def resolve_device(name: str | None, flag: str = "--device") -> wp.Device:
    """Warp's device for `name` (None: CUDA when present, else the CPU), or a ValueError naming
    `flag`, the value and the devices this machine has."""
    try:
        return wp.get_device(name)
    except (ValueError, RuntimeError) as err:
        cuda = [str(d) for d in wp.get_cuda_devices()]
        allowed = f"cpu or one of {cuda}" if cuda else "cpu (this machine has no CUDA device)"
        raise ValueError(f"{flag} = {name!r} is invalid: allowed {allowed}") from err
