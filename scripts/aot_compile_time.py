"""Cold-cache compile time of the project's kernel modules for a CUDA architecture, on this machine
(no GPU needed: Warp's NVRTC builds cubins ahead of time); figures in NOTES.md, "Cold start-up".

    python scripts/aot_compile_time.py [--backward] [--arch 90]

Each module is compiled into a fresh folder, one after the other, with its backward kernels
(--backward) or forward only, and the seconds per module are printed.
"""

import dataclasses
import importlib
import tempfile
import time

import tyro
import warp as wp

MODULES = (
    "kernels.state",
    "kernels.observations",
    "kernels.rewards",
    "kernels.resets",
    "kernels.commands",
    "kernels.control",
    "kernels.curriculum",
    "kernels.randomisation",
    "kernels.heightfield",
    "kernels.hfield_contacts",
    "kernels.hfield_collision",
    "kernels.gim",
)


@dataclasses.dataclass
class CompileTimeConfig:
    backward: bool = False
    """Compile the backward kernels too (Warp's default; the project's modules turn them off)."""
    arch: int = 90
    """CUDA architecture (90: H100 / H200)."""


def main(cfg: CompileTimeConfig) -> None:
    wp.config.quiet = True
    wp.init()
    total = 0.0
    with tempfile.TemporaryDirectory() as root:
        for name in MODULES:
            importlib.import_module(name)
            module = wp.get_module(name)
            module.options["enable_backward"] = cfg.backward
            t = time.perf_counter()
            wp.compile_aot_module(name, arch=cfg.arch, module_dir=f"{root}/{name}", use_ptx=False)
            seconds = time.perf_counter() - t
            total += seconds
            print(f"{name:28s} {seconds:6.1f} s")
    print(f"total {total:.1f} s for sm_{cfg.arch}, backward kernels {'on' if cfg.backward else 'off'}")


if __name__ == "__main__":
    main(tyro.cli(CompileTimeConfig))
