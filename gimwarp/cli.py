"""Checks of a command's values before any work (terrain, model, checkpoints, device memory): a bad
value is a ValueError naming the flag, the value and what is allowed."""

from __future__ import annotations

import warp as wp

from gimwarp.config import is_int, is_number_in


def invalid(flag: str, value, allowed: str) -> ValueError:
    """The error of every check here: "<flag> = <value> is invalid: allowed <allowed>"."""
    return ValueError(f"{flag} = {value!r} is invalid: allowed {allowed}")


def resolve_device(name: str | None, flag: str = "--device") -> wp.Device:
    """Warp's device for `name` (None: CUDA when present, else the CPU), or a ValueError naming
    `flag`, the value and the devices this machine has."""
    try:
        return wp.get_device(name)
    except (ValueError, RuntimeError) as err:
        cuda = [str(d) for d in wp.get_cuda_devices()]
        allowed = f"cpu or one of {cuda}" if cuda else "cpu (this machine has no CUDA device)"
        raise invalid(flag, name, allowed) from err


def check_int(flag: str, value, low: int) -> None:
    """`value` an integer >= low (bools are not integers here)."""
    if not (is_int(value) and value >= low):
        raise invalid(flag, value, f"an integer >= {low}")


def check_positive(flag: str, value) -> None:
    """`value` a finite number > 0."""
    if not is_number_in(value, 0.0, open_low=True):
        raise invalid(flag, value, "a finite number > 0")


def check_choice(flag: str, value, choices) -> None:
    """`value` one of `choices`."""
    if value not in choices:
        raise invalid(flag, value, f"one of {list(choices)}")
