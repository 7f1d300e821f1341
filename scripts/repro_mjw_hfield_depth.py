"""A sphere whose centre is just below a heightfield's surface: contact depths of MuJoCo Warp
against C MuJoCo, with nothing of this project (a standalone report for MuJoCo Warp).

    python scripts/repro_mjw_hfield_depth.py [--spheres 400] [--below 0.003] [--no-native-ccd] [--margin M]

A 2 x 2 m heightfield of 41 x 41 samples (0.05 m) with random heights up to 0.2 m, and `spheres`
free spheres of radius 0.022 m at random xy, each placed so that its centre is `below` m under the
surface at its xy (so its true penetration is radius + below, about 2.5 cm). One world per sphere in
MuJoCo Warp (the same model, one sphere enabled per world through its position: the others are
parked 10 m up), and the same states in C MuJoCo. Prints how many spheres get a contact deeper
than 0.1 m in each engine, how many of MuJoCo Warp's contacts are deeper than C's deepest for
their sphere by 1 mm, 1 cm and 5 cm, and the worst ones.
"""

import argparse

import mujoco
import mujoco_warp as mjw
import numpy as np
import warp as wp

RADIUS = 0.022


def model(heights: np.ndarray, size: float, top: float) -> mujoco.MjModel:
    n = heights.shape[0]
    xml = f"""
<mujoco>
  <option timestep="0.005"/>
  <asset><hfield name="terrain" nrow="{n}" ncol="{n}" size="{size / 2} {size / 2} {top} 0.5"/></asset>
  <worldbody>
    <geom name="terrain" type="hfield" hfield="terrain"/>
    <body name="ball" pos="0 0 1">
      <freejoint/><geom name="ball" type="sphere" size="{RADIUS}" mass="0.1"/>
    </body>
  </worldbody>
</mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    m.hfield_data[:] = (heights / top).ravel()
    return m


def surface(heights: np.ndarray, size: float, x: float, y: float) -> float:
    """MuJoCo's heightfield surface at (x, y): the two triangles of each cell, as in its collider."""
    n = heights.shape[0]
    step = size / (n - 1)
    u, v = (x + size / 2) / step, (y + size / 2) / step
    c, r = min(int(u), n - 2), min(int(v), n - 2)
    fu, fv = u - c, v - r
    h00, h10, h01, h11 = heights[r, c], heights[r, c + 1], heights[r + 1, c], heights[r + 1, c + 1]
    if fu >= fv:  # lower-right triangle (00, 10, 11)
        return h00 + fu * (h10 - h00) + fv * (h11 - h10)
    return h00 + fv * (h01 - h00) + fu * (h11 - h01)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spheres", type=int, default=400)
    parser.add_argument(
        "--below", type=float, default=0.003, help="sphere centre this far under the surface, m"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-native-ccd", action="store_true", help="set mjDSBL_NATIVECCD")
    parser.add_argument("--margin", type=float, default=0.0, help="sphere margin (and gap), m")
    args = parser.parse_args()
    wp.config.quiet = True
    rng = np.random.default_rng(args.seed)
    size, top, n = 2.0, 0.2, 41
    heights = rng.uniform(0.0, top, (n, n))
    m = model(heights, size, top)
    if args.no_native_ccd:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    ball = m.geom("ball").id
    m.geom_margin[ball] = m.geom_gap[ball] = args.margin
    xy = rng.uniform(-0.8, 0.8, (args.spheres, 2))
    qpos = np.zeros((args.spheres, 7))
    qpos[:, :2] = xy
    qpos[:, 2] = [surface(heights, size, x, y) - args.below for x, y in xy]
    qpos[:, 3] = 1.0
    d = mujoco.MjData(m)
    c_depth = np.zeros(args.spheres)
    for k, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        c_depth[k] = max([-d.contact[i].dist for i in range(d.ncon)], default=0.0)
    mm = mjw.put_model(m)
    dw = mjw.put_data(m, mujoco.MjData(m), nworld=args.spheres, nconmax=64 * args.spheres, njmax=256)
    dw.qpos.assign(qpos.astype(np.float32))
    mjw.forward(mm, dw)
    count = int(dw.nacon.numpy()[0])
    w_depth = np.zeros(args.spheres)
    np.maximum.at(w_depth, dw.contact.worldid.numpy()[:count], -dw.contact.dist.numpy()[:count])
    print(
        f"{args.spheres} spheres (radius {RADIUS} m), centre {args.below * 1000:.0f} mm under the surface: "
        f"C MuJoCo {mujoco.__version__} deepest {c_depth.max():.4f} m, deeper than 0.1 m in "
        f"{int((c_depth > 0.1).sum())}; MuJoCo Warp {mjw.__version__ if hasattr(mjw, '__version__') else ''} "
        f"deeper than 0.1 m in {int((w_depth > 0.1).sum())}"
    )
    over = -dw.contact.dist.numpy()[:count] - c_depth[dw.contact.worldid.numpy()[:count]]
    print(
        f"MuJoCo Warp's {count} contacts against C's deepest of their sphere: deeper by more than "
        + ", ".join(
            f"{label}: {int((over > x).sum())}"
            for label, x in (("1 mm", 1e-3), ("1 cm", 1e-2), ("5 cm", 5e-2))
        )
    )
    for k in np.argsort(-w_depth)[:5]:
        print(
            f"  sphere {k} at {np.round(qpos[k, :3], 4).tolist()}: "
            f"MuJoCo Warp {w_depth[k]:.3f} m, C {c_depth[k]:.4f} m"
        )


if __name__ == "__main__":
    main()
