"""Watch a trained policy: roll it out deterministically, render a few envs, plot tracking, export USD.

    python -m gimwarp.play --checkpoint logs/gimloco/<run>/model_2000.pt --video play.mp4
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

Rendering needs an OpenGL backend without a display: MUJOCO_GL when set, else the first of egl
(GPU driver or Mesa's software EGL), osmesa (Debian's libosmesa6) and glfw that can open a context,
probed in subprocesses because a backend is fixed once PyOpenGL loads.

Plot: commanded vs measured vx, vy, wz over time for env `plot_env` (PNG, matplotlib Agg).
USD: the terrain (terrains.usd_export.export_usd) with, per rendered env, its base pose as time
samples (/World/robot_<k>, with a box of the trunk's size) and every body's world pose
(/World/robot_<k>_bodies/<body>).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import torch
import warp as wp

from assets import go2

BACKENDS = ("egl", "osmesa", "glfw")
"""OpenGL backends tried in order when MUJOCO_GL is not set."""

_PROBE = textwrap.dedent(
    """
    import mujoco
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    r = mujoco.Renderer(m, 16, 16)
    r.update_scene(d)
    assert r.render().shape == (16, 16, 3)
    r.close()
    """
)

_chosen_backend: str | None = None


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
# OpenGL backend


def choose_gl_backend() -> str:
    """The MuJoCo OpenGL backend to render with (MUJOCO_GL set for this process); raises if none works.

    MUJOCO_GL, when set, is used as it is. Otherwise the candidates are probed in fresh processes, and
    the first that renders is installed in this one, also where mujoco was imported before.
    """
    global _chosen_backend
    if _chosen_backend is not None:
        return _chosen_backend
    errors = {}
    preset = os.environ.get("MUJOCO_GL")
    for backend in (preset,) if preset else BACKENDS:
        env = {**os.environ, "MUJOCO_GL": backend}
        env.pop("PYOPENGL_PLATFORM", None)
        if backend in ("egl", "osmesa"):
            env["PYOPENGL_PLATFORM"] = backend
        try:
            out = subprocess.run(
                [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120
            )
        except subprocess.TimeoutExpired:
            errors[backend] = "timed out"
            continue
        if out.returncode == 0:
            _install_backend(backend)
            _chosen_backend = backend
            return backend
        errors[backend] = (out.stderr.strip().splitlines() or ["failed"])[-1]
    tried = "; ".join(f"{k}: {v}" for k, v in errors.items())
    raise RuntimeError(
        f"No OpenGL backend for MuJoCo rendering works here ({tried}). Headless machines need EGL "
        "(the NVIDIA driver, or Mesa's libegl1 / libegl-mesa0) or OSMesa (apt-get install -y "
        "libosmesa6); or set MUJOCO_GL to a backend that works."
    )


def _install_backend(backend: str) -> None:
    os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    if "mujoco" not in sys.modules:
        return  # mujoco reads MUJOCO_GL at import
    from mujoco.rendering.classic import gl_context

    # mujoco was imported with another (or no) MUJOCO_GL: point its Renderer at the chosen context.
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    gl_context.GLContext = GLContext


# --------------------------------------------------------------------------------------------------
# Frames


NEAR_M, FAR_M = 0.05, 200.0
"""Distances of the renderer's clip planes from the camera, m."""


class Recorder:
    """Host-side drawing of worlds of the MuJoCo Warp state with mujoco.Renderer."""

    def __init__(
        self,
        mjm,
        width: int,
        height: int,
        distance: float,
        azimuth: float,
        elevation: float,
        haze: tuple[float, float] | None = None,
    ):
        """haze: (start, end) distances from the camera, m, of a linear fog of the model's fog
        colour, opaque from `end` on; None draws no fog."""
        import mujoco

        self.mujoco = mujoco
        self.mjm = mjm
        mjm.vis.global_.offwidth = max(int(mjm.vis.global_.offwidth), width)
        mjm.vis.global_.offheight = max(int(mjm.vis.global_.offheight), height)
        # MuJoCo's clip planes are fractions of the model's extent, which the terrain sets: on the
        # default grid (extent 247 m) the near plane sat 2.5 m from the camera, in front of the robot
        # at 2.2 m, and cut away the ground below the view (the black lower half of the frames).
        extent = float(mjm.stat.extent)
        mjm.vis.map.znear = NEAR_M / extent
        mjm.vis.map.zfar = max(FAR_M, 4.0 * distance) / extent
        if haze is not None:
            mjm.vis.map.fogstart, mjm.vis.map.fogend = haze[0] / extent, haze[1] / extent
        self.data = mujoco.MjData(mjm)
        self.renderer = mujoco.Renderer(mjm, height, width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = haze is not None

    def render(self, qpos: np.ndarray, lookat: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 image of one world at qpos, the camera looking at `lookat`."""
        self.data.qpos[:] = qpos
        self.mujoco.mj_forward(self.mjm, self.data)
        self.camera.lookat[:] = lookat
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


class WindowRecorder:
    """A Recorder that draws only the terrain within `radius` m of the robot it follows.

    Software OpenGL (Mesa's, on a machine without a GPU) draws every heightfield triangle twice a
    frame (the Go2 scene's light casts shadows): one 480 x 360 tile of the default grid (4201 x 2601
    samples at 0.05 m) took 7.5 s on 2 CPU cores, a window of radius 12 m 0.32 s
    (scripts/probe_render_cost.py, commit e78a981). Its model is
    gimwarp.scene.window_scene's; when the followed base has gone radius / 4 from the window's
    centre, a window around it replaces it (a new model and renderer, 0.3 s), so the ground in view
    is the terrain's own samples to at least 3/4 radius from the robot. A haze of the sky's horizon
    colour covers the ground from there on, where the window ends.
    """

    def __init__(self, grid, radius: float, xy, width: int, height: int, **camera):
        self.grid, self.radius = grid, float(radius)
        self.size, self.camera = (width, height), camera
        self.moves = 0
        """Times the window has moved."""
        # The window's edge stays >= 3/4 radius from the robot, so a haze opaque from there (from
        # the camera, 2 m behind the robot) hides it; it starts at 0.4 radius, but not before
        # 1 m past the robot, which it never covers.
        start = max(0.4 * self.radius, camera["distance"] + 1.0)
        self.haze = (start, max(0.75 * self.radius, start + 1.0))
        """The Recorder's haze, m from the camera."""
        self._show(self._window_at(xy))

    def render(self, qpos: np.ndarray, lookat: np.ndarray) -> np.ndarray:
        if np.max(np.abs(np.asarray(lookat[:2]) - self.centre)) > self.radius / 4:
            window = self._window_at(lookat)
            if not np.array_equal(window[2][:2], self.centre):  # else held at the terrain's edge
                self.recorder.close()
                self._show(window)
                self.moves += 1
        return self.recorder.render(qpos, lookat)

    def _window_at(self, xy) -> tuple:
        from terrains.mujoco_scene import hfield_window

        return hfield_window(self.grid, float(xy[0]), float(xy[1]), self.radius)

    def _show(self, window: tuple) -> None:
        """Draw from now on with a model of this window (hfield_window's result)."""
        from gimwarp.scene import window_scene

        self.mjm = window_scene(self.grid, window)
        self.recorder = Recorder(self.mjm, *self.size, **self.camera, haze=self.haze)
        self.centre = window[2][:2]

    def close(self) -> None:
        self.recorder.close()


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one bitmap size
        return ImageFont.load_default()


def caption(image: np.ndarray, lines: list[str]) -> np.ndarray:
    """The image with `lines` drawn top left on a dark band."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(image)
    draw = ImageDraw.Draw(img, "RGBA")
    font = _font(max(10, image.shape[0] // 24))
    boxes = [draw.textbbox((0, 0), line, font=font) for line in lines]
    line_h = max(b[3] - b[1] for b in boxes) + 4
    width = max(b[2] - b[0] for b in boxes) + 12
    draw.rectangle((0, 0, width, line_h * len(lines) + 8), fill=(0, 0, 0, 150))
    for k, line in enumerate(lines):
        draw.text((6, 4 + k * line_h), line, fill=(255, 255, 255, 255), font=font)
    return np.asarray(img)


def tile(images: list[np.ndarray]) -> np.ndarray:
    """Images of equal size in a near-square grid (blank tiles fill the last row)."""
    n = len(images)
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    h, w, c = images[0].shape
    out = np.zeros((rows * h, cols * w, c), dtype=np.uint8)
    for k, img in enumerate(images):
        r, q = divmod(k, cols)
        out[r * h : (r + 1) * h, q * w : (q + 1) * w] = img
    return out


class VideoWriter:
    """Frames streamed to a file: MP4 via imageio (imageio-ffmpeg) or an ffmpeg on PATH, GIF via PIL
    (kept as palette images until close: one byte a pixel). Fails at construction when MP4 has no
    encoder, before any roll-out work."""

    def __init__(self, path: str, fps: float):
        self.path = path
        self.fps = fps
        """Frames per second; may change until the first frame is appended."""
        ext = os.path.splitext(path)[1].lower()
        if ext not in (".mp4", ".gif"):
            raise ValueError(f"--video {path!r}: use a .mp4 or .gif file name")
        self._gif: list = []
        self._writer = self._proc = None
        self.size: tuple[int, int] | None = None
        if ext == ".gif":
            self.kind = "gif"
            return
        try:
            import imageio.v2  # noqa: F401

            self.kind = "imageio"
        except ImportError:
            self._ffmpeg = shutil.which("ffmpeg")
            if self._ffmpeg is None:
                raise RuntimeError(
                    f"--video {path!r}: MP4 needs imageio with imageio-ffmpeg (pip install imageio "
                    "imageio-ffmpeg) or an ffmpeg on PATH; a .gif needs neither"
                ) from None
            self.kind = "ffmpeg"

    def append(self, frame: np.ndarray) -> None:
        if self.kind == "gif":
            from PIL import Image

            self._gif.append(Image.fromarray(frame).convert("P", palette=Image.Palette.ADAPTIVE))
            return
        if self.size is None:
            h, w = frame.shape[:2]
            self.size = (h - h % 2, w - w % 2)  # yuv420p needs even sizes
            self._open(*self.size)
        h, w = self.size
        frame = np.ascontiguousarray(frame[:h, :w, :3])
        if self._writer is not None:
            self._writer.append_data(frame)
        else:
            self._proc.stdin.write(frame.tobytes())

    def _open(self, h: int, w: int) -> None:
        if self.kind == "imageio":
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(
                self.path, fps=self.fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1
            )
            return
        cmd = [self._ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24"]
        cmd += ["-s", f"{w}x{h}", "-r", f"{self.fps}", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p"]
        self._proc = subprocess.Popen([*cmd, self.path], stdin=subprocess.PIPE)

    def close(self) -> None:
        if self.kind == "gif":
            if self._gif:
                self._gif[0].save(
                    self.path,
                    save_all=True,
                    append_images=self._gif[1:],
                    duration=round(1000 / self.fps),
                    loop=0,
                )
            self._gif = []
        elif self._writer is not None:
            self._writer.close()
        elif self._proc is not None:
            self._proc.stdin.close()
            if self._proc.wait() != 0:
                raise RuntimeError(f"ffmpeg failed writing {self.path!r} (exit {self._proc.returncode})")


def write_video(path: str, frames: list[np.ndarray], fps: float) -> None:
    """Write frames ((H, W, 3) uint8) to path (.mp4 or .gif) at fps."""
    writer = VideoWriter(path, fps)
    for f in frames:
        writer.append(f)
    writer.close()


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
        images = []
        for k in range(n_show):
            img = recorders[k].render(qpos[k], env.base_pos.numpy()[k])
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
            if poses is not None or (recorders is not None and (t + 1) % cfg.render_every == 0):
                qpos = env.d.qpos.numpy()
                if poses is not None:
                    record_poses(t + 1, qpos)
                if recorders is not None and (t + 1) % cfg.render_every == 0:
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
