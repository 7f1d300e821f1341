"""MuJoCo Warp's heightfield contacts against C MuJoCo's for feet slightly inside the terrain, on
the default grid, on the CPU: the evidence for the spawn rule in kernels/resets.py.

    python scripts/probe_hfield_contacts.py [--num-envs 256] [--depth 0.025]

Every env is reset at a random terrain level (the env's own reset: random pose, xy and yaw); the
script counts the envs that diverge in one env step from there (zero actions). Then, from the same
reset states, each base is lowered until its lowest foot sphere is `depth` inside the terrain
under its centre.
Both engines compute the contacts of these same states (mj_forward / mujoco_warp.forward, same
model); the script counts the envs where MuJoCo Warp returns a contact deeper than 10 x the deepest
C contact of that env, or a foot contact whose normal is closer to horizontal than 60 degrees where
C has none, and prints the worst ones.
"""

import argparse

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from assets import go2
from gimwarp.bench import env_config
from gimwarp.env import Go2Env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--depth", type=float, default=0.025, help="lowest foot this far inside, m")
    args = parser.parse_args()
    wp.config.quiet = True
    n = args.num_envs
    # MuJoCo Warp's own collision of the feet and legs, as it was when this probe was written
    env = Go2Env(env_config(n, "grid", project_hfield_collision=False), device="cpu")
    state = env.curriculum_state_dict()
    state["terrain_level"] = np.random.default_rng(0).integers(0, env.num_levels, n).astype(np.int32)
    env.load_curriculum_state_dict(state)
    m, grid = env.mjm, env.scene.grid
    feet = [m.geom(name).id for name in go2.FOOT_GEOMS]
    radius = float(m.geom_size[feet[0]][0])
    qpos = env.d.qpos.numpy().astype(np.float64)
    # First, the reset as it is: how many of these envs diverge in their first step (zero actions).
    env.step(torch.zeros((n, 12), device=env.device))
    print(f"{n} envs reset at random levels: {int(env.counters.numpy()[0])} diverged in the first step")
    data = mujoco.MjData(m)
    c_deepest, c_sideways = np.zeros(n), np.zeros(n, bool)
    for e in range(n):
        data.qpos[:] = qpos[e]
        mujoco.mj_kinematics(m, data)
        p = data.geom_xpos[feet]
        gap = p[:, 2] - radius - grid.height_at(p[:, 0], p[:, 1])
        qpos[e, 2] -= gap.min() + args.depth
        data.qpos[:] = qpos[e]
        data.qvel[:] = 0
        mujoco.mj_forward(m, data)
        dist = np.array([data.contact[i].dist for i in range(data.ncon)])
        normal_z = np.array([data.contact[i].frame[2] for i in range(data.ncon)])
        c_deepest[e] = -dist.min() if data.ncon else 0.0
        c_sideways[e] = bool(np.any(normal_z < 0.5)) if data.ncon else False
    model = mjw.put_model(m)
    d = mjw.put_data(m, mujoco.MjData(m), nworld=n, nconmax=64 * n, njmax=512)
    d.qpos.assign(qpos.astype(np.float32))
    mjw.forward(model, d)
    count = int(d.nacon.numpy()[0])
    world = d.contact.worldid.numpy()[:count]
    dist = d.contact.dist.numpy()[:count]
    normal_z = d.contact.frame.numpy()[:count, 0, 2]
    w_deepest = np.zeros(n)
    w_sideways = np.zeros(n, bool)
    np.maximum.at(w_deepest, world, -dist)
    np.logical_or.at(w_sideways, world, normal_z < 0.5)
    deep = w_deepest > 10 * np.maximum(c_deepest, 1e-3)
    sideways = w_sideways & ~c_sideways
    print(
        f"{n} envs, lowest foot {args.depth * 100:.1f} cm inside the terrain: C MuJoCo's deepest contact "
        f"{c_deepest.max() * 100:.1f} cm; MuJoCo Warp returns a contact over 10 x deeper in {deep.sum()} "
        "envs "
        f"and a sideways foot contact C does not have in {sideways.sum()}"
    )
    for e in np.argsort(-w_deepest)[:5]:
        print(f"  env {e}: MuJoCo Warp deepest {w_deepest[e]:.3f} m, C MuJoCo deepest {c_deepest[e]:.3f} m")


if __name__ == "__main__":
    main()
