"""Drawing worlds of the MuJoCo Warp state on the host, for gimwarp.play: the OpenGL backend,
the renderers (the whole scene, or a window of the terrain around the followed robot), captioned
tiles and the video writer.

Rendering needs an OpenGL backend without a display: MUJOCO_GL when set, else the first of egl
(GPU driver or Mesa's software EGL), osmesa (Debian's libosmesa6) and glfw that can open a context,
probed in subprocesses because a backend is fixed once PyOpenGL loads.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np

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
