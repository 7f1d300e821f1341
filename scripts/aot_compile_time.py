"""Cold-cache compile time of the project's kernel modules for a CUDA architecture, on this machine
(no GPU needed: Warp's NVRTC builds cubins ahead of time); figures in NOTES.md, "Cold start-up".

    python scripts/aot_compile_time.py [--backward] [--arch 90] [--nvdisasm PATH]

Each module is compiled into a fresh folder, one after the other, with its backward kernels
(--backward) or forward only, and the seconds per module are printed; with --nvdisasm (CUDA's
disassembler) also each kernel's registers per thread and stack frame, read from the cubin, for
the per-geom-type kernels of the heightfield guard and collision too.
"""

import dataclasses
import importlib
import subprocess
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
    "kernels.gim_update",
)


@dataclasses.dataclass
class CompileTimeConfig:
    backward: bool = False
    """Compile the backward kernels too (Warp's default; the project's modules turn them off)."""
    arch: int = 90
    """CUDA architecture (90: H100 / H200)."""
    nvdisasm: str | None = None
    """Path of nvdisasm: also print registers and stack per kernel."""


def _resources(nvdisasm: str, cubin: str) -> list[tuple[str, str, int]]:
    """(kernel, attribute, value) for EIATTR_REGCOUNT and EIATTR_MIN_STACK_SIZE of a cubin's
    forward kernels."""
    text = subprocess.run([nvdisasm, cubin], capture_output=True, text=True, check=True).stdout
    out, attr, words = [], None, []
    for line in text.splitlines():
        if "nvinfo : EIATTR_" in line:
            attr, words = line.split()[-1], []
        elif attr in ("EIATTR_REGCOUNT", "EIATTR_MIN_STACK_SIZE") and ".word" in line:
            words.append(line.split()[-1])
            if len(words) == 2:
                kernel = words[0].split("(")[1].rstrip(")")
                if kernel.endswith("_forward"):
                    out.append((kernel, attr[7:].lower(), int(words[1], 16)))
                attr = None
    return out


def main(cfg: CompileTimeConfig) -> None:
    wp.config.quiet = True
    wp.init()
    from kernels.hfield_collision import _collide_kernel
    from kernels.hfield_contacts import _screen_kernel

    total = 0.0
    modules = [importlib.import_module(name) and wp.get_module(name) for name in MODULES]
    # the per-type kernels live in modules of their own (module="unique")
    modules += [
        make(capsules).module for make in (_collide_kernel, _screen_kernel) for capsules in (False, True)
    ]
    with tempfile.TemporaryDirectory() as root:
        for k, module in enumerate(modules):
            module.options["enable_backward"] = cfg.backward
            t = time.perf_counter()
            cubins = wp.compile_aot_module(module, arch=cfg.arch, module_dir=f"{root}/{k}", use_ptx=False)
            seconds = time.perf_counter() - t
            total += seconds
            print(f"{module.name[:40]:40s} {seconds:6.1f} s")
            if cfg.nvdisasm:
                for kernel, attr, value in _resources(cfg.nvdisasm, str(cubins[0])):
                    print(f"    {kernel[:60]:60s} {attr} {value}")
    print(f"total {total:.1f} s for sm_{cfg.arch}, backward kernels {'on' if cfg.backward else 'off'}")


if __name__ == "__main__":
    main(tyro.cli(CompileTimeConfig))
