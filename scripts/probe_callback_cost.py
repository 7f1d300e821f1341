"""What a contactfilter callback costs inside MuJoCo Warp's captured step (figures in NOTES.md).

    python scripts/probe_callback_cost.py [--num-envs 4096] [--steps 50] [--device cuda]

gimwarp.bench measured the guard's env step 2.7 ms slower than MuJoCo Warp's alone at 4096 envs
(H100), where the kernel profile (eager) put the guard's two kernels at 0.375 ms. This probe builds
the guarded env, runs it with random actions (bench's load), and after each env step times
`decimation` x mujoco_warp.step from the env's state (restored before each) as a CUDA graph (CUDA
events; the CPU: wall clock) with each of these callbacks captured in its own graph:

- none: MuJoCo Warp alone (bench's raw ceiling);
- noop: a callback that launches nothing;
- screen: the guard's screens (spheres', capsules') alone, its queue reset included;
- guard: the guard as the env runs it (screen, then the full search of the queued suspects);
- project: kernels/hfield_collision.py on the same contacts (appended to MuJoCo Warp's: a cost
  probe, not physics);
- pd, pd+guard: the env's own physics stage (its PD kernel before each substep, as in env.step),
  without and with the guard: what gimwarp.bench's physics figure times against "none".

Beside each time it prints the solver's iteration count (mean over worlds, and the largest): the
captured solver loop runs until the last world converges, so corrected contacts that converge
slower cost physics time that no kernel of the guard shows.
"""

import dataclasses

import mujoco_warp as mjw
import torch
import tyro
import warp as wp

from gimwarp.bench import _graph_or_call, env_config
from gimwarp.env import Go2Env
from kernels import hfield_collision, hfield_contacts


@dataclasses.dataclass
class CallbackCostConfig:
    num_envs: int = 4096
    """Parallel envs."""
    steps: int = 50
    """Timed env steps per callback (after 20 untimed ones)."""
    device: str | None = None
    """Warp device; None: CUDA when present."""


def main(cfg: CallbackCostConfig) -> None:
    env = Go2Env(env_config(cfg.num_envs, "grid", project_hfield_collision=False), device=cfg.device)
    dev = env.wp_device
    guard = env.m.callback.contactfilter
    terrain = env.scene.terrain_geom
    size = env.hfield_guard_size
    suspects = wp.zeros(env.d.contact.dist.shape[0], dtype=int, device=dev)
    nsuspect = wp.zeros(1, dtype=int, device=dev)
    half = size.numpy()
    spheres = wp.array(
        [g for g in range(len(half)) if half[g, 0] > 0 and half[g, 1] == 0], dtype=int, device=dev
    )
    capsules = wp.array([g for g in range(len(half)) if half[g, 1] > 0], dtype=int, device=dev)

    def screen(m, d):
        c = d.contact
        nsuspect.zero_()
        for capsules in (False, True):
            wp.launch(
                hfield_contacts._screen_kernel(capsules),
                dim=c.dist.shape[0],
                inputs=[
                    env.hfield, terrain, size, hfield_contacts.TOLERANCE, d.geom_xpos, d.geom_xmat,
                    d.nacon, c.geom, c.worldid, c.dist, c.type,
                ],
                outputs=[suspects, nsuspect],
            )  # fmt: skip

    block_max = hfield_collision.block_max_heights(env.hfield)

    def project(m, d):
        hfield_collision.collide_hfield(m, d, env.hfield, block_max, terrain, spheres, capsules, size)

    callbacks = {
        "none": None,
        "noop": lambda m, d: None,
        "screen": screen,
        "guard": guard,
        "project": project,
    }
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.empty((cfg.num_envs, 12), device=env.device)

    def env_step():
        actions.uniform_(-1.0, 1.0, generator=gen)
        env.step(actions)

    with wp.ScopedDevice(dev):
        replays = {}
        for name, cb in callbacks.items():

            def physics(cb=cb):
                env.m.callback.contactfilter = cb
                try:
                    for _ in range(env.cfg.sim.decimation):
                        mjw.step(env.m, env.d)
                finally:
                    env.m.callback.contactfilter = guard

            replays[name] = _graph_or_call(physics, dev)

        def env_physics(cb=None):
            env.m.callback.contactfilter = cb
            try:
                env._physics()
            finally:
                env.m.callback.contactfilter = guard

        # the env's own physics stage (the PD kernel before every substep), without and with the
        # guard: what gimwarp.bench's physics figure times, against its raw ceiling ("none")
        replays["pd"] = _graph_or_call(env_physics, dev)
        replays["pd+guard"] = _graph_or_call(lambda: env_physics(guard), dev)
        for fn in replays.values():
            fn()  # on the CPU the first call compiles (on CUDA the capture did)
        for _ in range(20):
            env_step()
        totals = dict.fromkeys(replays, 0.0)
        # the solver iterates until every world converges (at most opt.iterations): a callback
        # that changes the contacts can change the captured step's cost through this count alone
        niter_mean = dict.fromkeys(replays, 0.0)
        niter_max = dict.fromkeys(replays, 0)
        for _ in range(cfg.steps):
            env_step()
            # every variant replays from the env's own state (else each would start where the one
            # before it left the robots, 4 uncontrolled physics steps further)
            snap = env.state_dict()
            for name, fn in replays.items():
                env.load_state_dict(snap)
                if dev.is_cuda:
                    a, b = wp.Event(dev, enable_timing=True), wp.Event(dev, enable_timing=True)
                    wp.record_event(a)
                    fn()
                    wp.record_event(b)
                    wp.synchronize_device(dev)
                    totals[name] += wp.get_event_elapsed_time(a, b)
                else:
                    import time

                    t = time.perf_counter()
                    fn()
                    totals[name] += 1e3 * (time.perf_counter() - t)
                niter = env.d.solver_niter.numpy()  # of the last of the decimation steps
                niter_mean[name] += float(niter.mean())
                niter_max[name] = max(niter_max[name], int(niter.max()))
            env.load_state_dict(snap)
    print(f"{cfg.num_envs} envs on {dev} ({dev.name}), {cfg.steps} env steps of random actions")
    print(f"solver: at most {env.m.opt.iterations} iterations; niter of the last physics step")
    base = totals["none"] / cfg.steps
    for name, total in totals.items():
        ms = total / cfg.steps
        print(
            f"{name:>8}: {ms:7.3f} ms per {env.cfg.sim.decimation} physics steps ({ms - base:+.3f} vs none)"
            f"  solver niter mean {niter_mean[name] / cfg.steps:.2f} max {niter_max[name]}"
        )


if __name__ == "__main__":
    main(tyro.cli(CallbackCostConfig))
