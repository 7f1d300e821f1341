"""How fast each policy walks and turns for a commanded speed, and what its estimator reads, on a
Table I cell.

Table I's linear [-2, 2] m/s range asks for up to twice the 1 m/s forward command the grid runs
trained on. This rolls each checkpoint out on one cell (gimwarp.evaluate's env and protocol:
standstill start, a new command every 25 steps, a trial counted until its first fall) and bins the
counted steps by the commanded planar speed |cmd_xy|: the base's speed along the command one step
later (mean), its speed across it (RMS), and for the estimator variants the estimator's velocity
along the command at the step before (v_hat, in m/s: the regression target is the next step's base
velocity x lin_vel_scale), with its RMS error against that next step's velocity. Where the range
commands a yaw rate, a second table bins the counted steps by |cmd_wz|: the yaw rate one step later
in the command's direction (mean) and its RMS error against the command (rad/s). A policy.onnx
(with its gim.json) runs too, without v_hat (the exported graph returns the actions alone):

    python scripts/probe_command_speed.py --checkpoints A.pt B/policy.onnx --device cpu --num-envs 128
"""

import dataclasses

import numpy as np
import torch
import tyro

from gimwarp.env import Go2Env
from gimwarp.evaluate import RANGES, TERRAINS, alive_mask, eval_env_config, rollout
from gimwarp.export import load_policy


@dataclasses.dataclass
class Args:
    checkpoints: tuple[str, ...]
    """model_<it>.pt files written by train.py or exported policy.onnx files (any variant; v_hat only
    for a checkpoint of a variant with an estimator)."""
    terrain: str = "slopes"
    """Table I terrain (gimwarp.evaluate's TERRAINS)."""
    command_range: str = "linear"
    """Table I command range (gimwarp.evaluate's RANGES)."""
    num_envs: int = 128
    """Trials (one env each)."""
    steps: int = 500
    """Policy steps per trial (Table I's 500)."""
    difficulty: float = 0.5
    """Terrain difficulty (Table I's 0.5)."""
    seed: int = 1
    """Seed of the commands, the robots' randomisation and the terrain layout."""
    device: str = "cpu"
    """Warp / torch device."""
    bin_edges: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 2.9)
    """Edges of the commanded planar speed's bins (m/s; the linear range's corners reach 2.83)."""
    yaw_bin_edges: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0)
    """Edges of the commanded yaw rate's bins (rad/s; Table I's ranges reach 2; the grid runs
    trained up to 1.57, the heading rule's limit)."""


def roll(path: str, args: Args) -> dict[str, np.ndarray]:
    """gimwarp.evaluate's rollout of one cell, with the estimator's velocity recorded at each policy
    call (the step's observation); the counted steps' command (K, 3), planar velocity and v_hat
    (K, 2) and yaw rate (K,)."""
    actor, cfg = load_policy(path)
    env_cfg = eval_env_config(
        cfg.env, args.terrain, RANGES[args.command_range], num_envs=args.num_envs, steps=args.steps,
        difficulty=args.difficulty, seed=args.seed, cols=4,
    )  # fmt: skip
    env = Go2Env(env_cfg, device=args.device)
    actor.to(env.device)
    scale = cfg.env.observations.lin_vel_scale
    vhat = []

    def recording_actor(obs):
        if hasattr(actor, "estimate"):
            vhat.append(actor.estimate(obs)[0][:, :2] / scale)
        return actor(obs)

    log = rollout(env, recording_actor, args.steps)
    alive = alive_mask(log["terminated"]).cpu()
    out = {"cmd": log["command"], "vel": log["lin_vel_xy"], "wz": log["ang_vel_z"]}
    out["vhat"] = torch.stack(vhat) if vhat else torch.full_like(out["vel"], float("nan"))
    return {k: v.cpu()[alive].numpy() for k, v in out.items()}


def main(args: Args) -> None:
    if args.terrain not in TERRAINS:
        raise ValueError(f"--terrain {args.terrain!r} is invalid: allowed {list(TERRAINS)}")
    if args.command_range not in RANGES:
        raise ValueError(f"--command-range {args.command_range!r} is invalid: allowed {list(RANGES)}")
    crange = RANGES[args.command_range]
    print(
        f"{args.terrain}, {args.command_range}: {args.num_envs} trials x {args.steps} steps, difficulty "
        f"{args.difficulty}, seed {args.seed}, device {args.device}; counted steps per bin"
    )
    if crange.lin > 0:
        print(
            "  of |cmd_xy|: speed along the command (mean), across it (RMS), v_hat along it (mean), "
            "v_hat's RMS error (m/s)"
        )
    if crange.ang > 0:
        print("  of |cmd_wz|: yaw rate toward the command (mean), its RMS error against the command (rad/s)")
    for path in args.checkpoints:
        r = roll(path, args)
        print(path)
        if crange.lin > 0:
            print_speed_table(r, np.asarray(args.bin_edges))
        if crange.ang > 0:
            print_yaw_table(r, np.asarray(args.yaw_bin_edges))


def _bins(values: np.ndarray, edges: np.ndarray):
    """(lower edge, upper edge, mask of the values in it) for each non-empty bin between edges."""
    which = np.digitize(values, edges)
    for b in range(1, len(edges)):
        m = which == b
        if m.any():
            yield edges[b - 1], edges[b], m


def print_speed_table(r: dict[str, np.ndarray], edges: np.ndarray) -> None:
    cmd = r["cmd"][:, :2]
    speed = np.linalg.norm(cmd, axis=-1)
    unit = cmd / np.maximum(speed, 1e-6)[:, None]
    along = (r["vel"] * unit).sum(-1)
    across = r["vel"][:, 1] * unit[:, 0] - r["vel"][:, 0] * unit[:, 1]
    vhat_along = (r["vhat"] * unit).sum(-1)
    vhat_err = np.linalg.norm(r["vhat"] - r["vel"], axis=-1)
    print(f"  {'|cmd| (m/s)':>12} {'steps':>7} {'along':>7} {'across':>7} {'v_hat':>7} {'error':>7}")
    for lo, hi, m in _bins(speed, edges):
        print(
            f"  [{lo:.1f}, {hi:.1f}) {int(m.sum()):>7} {along[m].mean():>7.3f} "
            f"{np.sqrt((across[m] ** 2).mean()):>7.3f} {vhat_along[m].mean():>7.3f} "
            f"{np.sqrt((vhat_err[m] ** 2).mean()):>7.3f}"
        )


def print_yaw_table(r: dict[str, np.ndarray], edges: np.ndarray) -> None:
    cmd = r["cmd"][:, 2]
    toward = r["wz"] * np.sign(cmd)  # the yaw rate in the command's direction
    err = r["wz"] - cmd
    print(f"  {'|cmd_wz| (rad/s)':>16} {'steps':>7} {'toward':>7} {'rms err':>7}")
    for lo, hi, m in _bins(np.abs(cmd), edges):
        print(
            f"  [{lo:.1f}, {hi:.1f}) {'':>4} {int(m.sum()):>7} {toward[m].mean():>7.3f} "
            f"{np.sqrt((err[m] ** 2).mean()):>7.3f}"
        )


if __name__ == "__main__":
    main(tyro.cli(Args))
