"""Watch a trained policy: roll it out deterministically, render a few envs, plot tracking, export USD.

    python -m gimwarp.play --checkpoint logs/gimloco/<run>/model_1999.pt --video play.mp4
    python -m gimwarp.play --checkpoint model.pt --video play.gif --plot tracking.png --usd traj.usda \\
        --num-envs 4 --steps 500 --device cpu

The env is the checkpoint's training env (its terrain, commands and randomisation), with `num_envs`
envs that start their episodes at step 0. Each step the actor's mean action drives it (no sampling).

Video: every `render_every` steps the first `render_envs` worlds are drawn on the host: their qpos is
copied from the MuJoCo Warp state into a host MjData, mj_forward, and mujoco.Renderer draws it with
a camera that follows that robot's base, on the terrain within `render_radius` of it (a window of the
heightfield that moves with the robot); the frame is a grid of tiles, one per env, each captioned
with the command (vx, vy, wz) and the measured base-frame velocity. MP4 goes through imageio (with
imageio-ffmpeg) or an `ffmpeg` on PATH; GIF needs only PIL (matplotlib's dependency).

Rendering (gimwarp.render) needs an OpenGL backend without a display: MUJOCO_GL when set, else
the first of egl, osmesa and glfw that can open a context.

Plot: commanded vs measured vx, vy, wz over time for env `plot_env` (PNG, matplotlib Agg).
USD: the terrain (terrains.usd_export.export_usd) with, per rendered env, its base pose as time
samples (/World/robot_<k>, with a box of the trunk's size) and every body's world pose
(/World/robot_<k>_bodies/<body>).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import warp as wp

from assets import go2
from gimwarp.cli import resolve_device
from gimwarp.render import Recorder, VideoWriter, WindowRecorder, caption, choose_gl_backend, tile


@dataclasses.dataclass
class PlayConfig:
    checkpoint: str
    """A model_<it>.pt written by train.py, or an exported policy.onnx (gim.json beside it)."""
    video: str | None = None
    """Write the rendered rollout here: .mp4 (imageio or ffmpeg) or .gif (PIL)."""
    num_envs: int = 4
    """Parallel envs of the rollout."""
    steps: int = 500
    """Policy steps (50 Hz: 500 = 10 s)."""
    device: str | None = None
    """Warp device; None: CUDA when present, else CPU."""
    usd: str | None = None
    """Write the terrain and the rendered envs' trajectories as USD here (.usd, .usda, .usdc)."""
    plot: str | None = None
    """Write the tracking plot (commanded vs measured vx, vy, wz of env `plot_env`) here (PNG)."""
    render_envs: int = 4
    """Envs drawn as tiles of the video, and exported to USD (the first ones; at most num_envs)."""
    render_every: int = 2
    """Policy steps per video frame (2: 25 frames per second)."""
    width: int = 480
    """Width of one env's tile, pixels."""
    height: int = 360
    """Height of one env's tile, pixels."""
    camera_distance: float = 2.2
    """Camera distance from the followed base, metres."""
    camera_azimuth: float = 135.0
    """Camera azimuth in the world frame, degrees (the camera follows position, not heading)."""
    camera_elevation: float = -25.0
    """Camera elevation, degrees."""
    plot_env: int = 0
    """Env whose tracking is plotted."""
    render_radius: float | None = 12.0
    """Draw the terrain within this many metres of each followed robot (WindowRecorder; software
    OpenGL took 7.5 s a tile for the default grid's whole heightfield, 0.32 s for 12 m); None: all."""
    eval_mode: bool = False
    """Run the env in evaluation mode (commands resampled every eval_command_interval steps, no
    curricula) instead of the training settings."""


# --------------------------------------------------------------------------------------------------
# Plot and USD


def plot_tracking(path: str, times: np.ndarray, command: np.ndarray, measured: np.ndarray, resets, env: int):
    """Commanded vs measured vx, vy, wz of one env over time (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    labels = (("vx", "m/s"), ("vy", "m/s"), ("wz", "rad/s"))
    for k, (ax, (name, unit)) in enumerate(zip(axes, labels, strict=True)):
        ax.plot(times, command[:, k], color="tab:orange", lw=1.5, label="command")
        ax.plot(times, measured[:, k], color="tab:blue", lw=1.0, label="measured (base frame)")
        for t in resets:
            ax.axvline(t, color="grey", lw=0.8, ls=":")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"velocity tracking, env {env}" + (" (dotted: episode resets)" if len(resets) else ""))
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_usd(path: str, grid, mjm, dt: float, body_poses: np.ndarray, base_geom_size: np.ndarray):
    """Terrain + per env base trajectory (/World/robot_<k>) and body world poses.

    body_poses: (T, envs, nbody, 7) world position + quaternion (w, x, y, z) per body, body 1 the base.
    """
    from pxr import Gf, UsdGeom

    from terrains.usd_export import add_trajectory, export_usd

    stage = export_usd(grid, path, authored=False)
    times = np.arange(body_poses.shape[0]) * dt
    rate = 1.0 / dt
    for k in range(body_poses.shape[1]):
        base = body_poses[:, k, 1]
        xf = add_trajectory(stage, f"robot_{k}", times, base[:, :3], base[:, 3:], time_codes_per_second=rate)
        cube = UsdGeom.Cube.Define(stage, xf.GetPath().AppendChild("trunk"))
        cube.CreateSizeAttr(2.0)
        cube.AddScaleOp().Set(Gf.Vec3f(*base_geom_size.tolist()))
        UsdGeom.Xform.Define(stage, f"/World/robot_{k}_bodies")
        for b in range(1, mjm.nbody):
            pose = body_poses[:, k, b]
            add_trajectory(
                stage, f"robot_{k}_bodies/{mjm.body(b).name}", times, pose[:, :3], pose[:, 3:], rate
            )
    stage.GetRootLayer().Save()


# --------------------------------------------------------------------------------------------------
# Roll-out


def play(cfg: PlayConfig) -> dict:
    """Run the roll-out and write the requested files; returns their paths and a few numbers."""
    for name in ("num_envs", "steps", "render_every", "width", "height"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
    if not 0 <= cfg.plot_env < cfg.num_envs:
        raise ValueError(f"--plot-env {cfg.plot_env} is not an env of --num-envs {cfg.num_envs}")
    if (cfg.video or cfg.usd) and cfg.render_envs < 1:
        raise ValueError("--render-envs must be >= 1")
    if cfg.render_radius is not None and not cfg.render_radius > 0:
        raise ValueError(f"--render-radius must be > 0 m or None (all the terrain), got {cfg.render_radius}")
    video = None
    backend = None
    if cfg.video:
        # Before any work: a missing encoder or OpenGL backend fails in seconds.
        video = VideoWriter(cfg.video, fps=25.0)  # the env's rate is set below
        backend = choose_gl_backend()

    from gimwarp.config import replace
    from gimwarp.env import Go2Env
    from gimwarp.export import load_policy

    actor, tcfg = load_policy(cfg.checkpoint)
    env_cfg = replace(
        tcfg.env, num_envs=cfg.num_envs, eval_mode=cfg.eval_mode, **{"init.random_episode_start": False}
    )
    env = Go2Env(env_cfg, device=cfg.device)
    actor = actor.to(env.device)
    n_show = min(cfg.render_envs, cfg.num_envs)
    mjm = env.mjm
    base_body = env.base_body
    recorders = None
    if cfg.video:
        video.fps = 1.0 / (env.dt * cfg.render_every)
        camera = dict(
            distance=cfg.camera_distance, azimuth=cfg.camera_azimuth, elevation=cfg.camera_elevation
        )
        if cfg.render_radius is None:
            shared = Recorder(mjm, cfg.width, cfg.height, **camera)
            recorders = [shared] * n_show
        else:
            starts = env.base_pos.numpy()
            grid = env.scene.grid
            recorders = [
                WindowRecorder(grid, cfg.render_radius, starts[k], cfg.width, cfg.height, **camera)
                for k in range(n_show)
            ]
    host = None
    if cfg.usd:
        import mujoco

        host = mujoco.MjData(mjm)
    command = np.zeros((cfg.steps, 3), dtype=np.float32)
    measured = np.zeros((cfg.steps, 3), dtype=np.float32)
    resets: list[float] = []
    frames = 0
    poses = np.zeros((cfg.steps + 1, n_show, mjm.nbody, 7)) if cfg.usd else None

    def record_poses(t: int, qpos: np.ndarray) -> None:
        import mujoco

        for k in range(n_show):
            host.qpos[:] = qpos[k]
            mujoco.mj_kinematics(mjm, host)
            poses[t, k, :, :3] = host.xpos
            poses[t, k, :, 3:] = host.xquat

    def draw(qpos: np.ndarray, t: int) -> None:
        cmd, lin, ang = env.command.numpy(), env.base_lin_vel.numpy(), env.base_ang_vel.numpy()
        base = env.base_pos.numpy()
        images = []
        for k in range(n_show):
            img = recorders[k].render(qpos[k], base[k])
            c, v, w = cmd[k], lin[k], ang[k]
            images.append(
                caption(
                    img,
                    [
                        f"env {k}   t {t * env.dt:5.2f} s",
                        f"cmd  vx {c[0]:+.2f} vy {c[1]:+.2f} wz {c[2]:+.2f}",
                        f"meas vx {v[0]:+.2f} vy {v[1]:+.2f} wz {w[2]:+.2f}",
                    ],
                )
            )
        nonlocal frames
        video.append(tile(images))
        frames += 1

    obs = env.get_observations()
    with wp.ScopedDevice(env.wp_device):
        qpos = env.d.qpos.numpy()
        if poses is not None:
            record_poses(0, qpos)
        if recorders is not None:
            draw(qpos, 0)
        for t in range(cfg.steps):
            # The command this step tracks; its velocity is measured after the step.
            command[t] = env.command.numpy()[cfg.plot_env]
            with torch.no_grad():
                actions = actor(obs)
            obs, _, done, _ = env.step(actions)
            done_np = done.cpu().numpy()
            measured[t, :2] = env.base_lin_vel.numpy()[cfg.plot_env, :2]
            measured[t, 2] = env.base_ang_vel.numpy()[cfg.plot_env, 2]
            if done_np[cfg.plot_env]:
                resets.append((t + 1) * env.dt)
                measured[t] = np.nan  # the state after a reset is the new episode's
            draw_now = recorders is not None and (t + 1) % cfg.render_every == 0
            if poses is not None or draw_now:
                qpos = env.d.qpos.numpy()
                if poses is not None:
                    record_poses(t + 1, qpos)
                if draw_now:
                    draw(qpos, t + 1)
    out: dict = {"backend": backend, "frames": frames, "base_body": base_body}
    if recorders is not None:
        for r in set(recorders):
            r.close()
        video.close()
        out["video"] = cfg.video
    if cfg.plot:
        times = (np.arange(cfg.steps) + 1) * env.dt
        plot_tracking(cfg.plot, times, command, measured, resets, cfg.plot_env)
        out["plot"] = cfg.plot
    if cfg.usd:
        base_size = mjm.geom_size[mjm.geom(go2.BASE_GEOM).id]
        write_usd(cfg.usd, env.scene.grid, mjm, env.dt, poses, base_size)
        out["usd"] = cfg.usd
    ok = ~np.isnan(measured[:, 0])
    out["mean_abs_vx_error"] = float(np.mean(np.abs(measured[ok, 0] - command[ok, 0]))) if ok.any() else None
    return out


def main(cfg: PlayConfig) -> dict:
    resolve_device(cfg.device)
    out = play(cfg)
    if out["backend"]:
        print(f"rendered {out['frames']} frames with MUJOCO_GL={out['backend']}")
    for key in ("video", "plot", "usd"):
        if key in out:
            print(f"wrote {out[key]}")
    return out


if __name__ == "__main__":
    import tyro

    main(tyro.cli(PlayConfig))
