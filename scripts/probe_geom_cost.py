"""Raw mujoco_warp.step cost with some of the robot's geoms out of terrain collision (CPU proxy for
which heightfield pairs cost time; figures in NOTES.md).

    python scripts/probe_geom_cost.py [--off base thigh] [--num-envs 64] [--steps 40]

Builds the env on the grid with the named geoms' contype/conaffinity set to 0 before compiling
("base", or a leg part: "thigh", "calf", "foot" for all four legs), takes 30 env steps of random
actions (a realistic spread of contacts), then times raw mujoco_warp.step on those states.
"""

import dataclasses
import time

import mujoco
import torch
import tyro
import warp as wp


@dataclasses.dataclass
class ProbeConfig:
    off: tuple[str, ...] = ()
    """Geoms taken out of collision: "base", "thigh", "calf", "foot"."""
    num_envs: int = 64
    """Worlds."""
    steps: int = 40
    """Timed physics steps."""
    device: str = "cpu"
    """Warp device."""


def main(cfg: ProbeConfig) -> None:
    for name in cfg.off:
        if name not in ("base", "thigh", "calf", "foot"):
            raise ValueError(f"--off {name!r} is invalid: allowed base, thigh, calf, foot")
    wp.config.quiet = True
    import mujoco_warp as mjw

    from gimwarp.config import EnvConfig
    from gimwarp.env import Go2Env

    compile_spec = mujoco.MjSpec.compile

    def compile_without(spec):
        for name in cfg.off:
            for geom in [name] if name == "base" else [f"{leg}_{name}" for leg in ("FL", "FR", "RL", "RR")]:
                spec.geom(geom).contype, spec.geom(geom).conaffinity = 0, 0
        return compile_spec(spec)

    mujoco.MjSpec.compile = compile_without
    try:
        env = Go2Env(EnvConfig(num_envs=cfg.num_envs), device=cfg.device)
    finally:
        mujoco.MjSpec.compile = compile_spec
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        env.step((0.5 * torch.randn((cfg.num_envs, 12), generator=gen)).to(env.device))
    mjw.step(env.m, env.d)
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(cfg.steps):
        mjw.step(env.m, env.d)
    wp.synchronize()
    ms = (time.perf_counter() - t0) / cfg.steps * 1e3
    contacts = int(env.d.nacon.numpy()[0])
    print(f"off: {' '.join(cfg.off) or '-'}  {ms:.2f} ms per physics step  contacts {contacts}")


if __name__ == "__main__":
    main(tyro.cli(ProbeConfig))
