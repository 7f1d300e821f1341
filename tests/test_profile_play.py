"""The profiler and the viewer on Warp's CPU device: the kernel table covers the project's kernels,
each counted and placed in the stages that launch it, and a roll-out of a tiny untrained policy
writes a readable video, a plot of its tracking and a USD of its base poses, checked against the
env's own state during the same roll-out."""

import os

import numpy as np
import pytest

from gimwarp import play as play_mod
from gimwarp import profile as profile_mod
from gimwarp import render as render_mod
from gimwarp.profile import STAGES, format_report, profile_env
from tests.recording import recording_env_class
from tests.test_env import small_cfg
from tests.tiny_training import tiny_checkpoint

PROJECT_KERNELS = (
    "_compute_pd_torque",  # kernels/control.py
    "_compute_robot_state",  # kernels/state.py
    "_accumulate_contacts",
    "_compute_rewards",  # kernels/rewards.py
    "_check_terminations",  # kernels/resets.py
    "_reset_robots",
    "_advance_step",
    "_compute_observations",  # kernels/observations.py
    "_update_history",
    "_encode_window",  # kernels/gim_update.py
    "_resample_actuation",  # kernels/randomisation.py
    "_sample_commands",  # kernels/commands.py
)


@pytest.fixture(scope="module")
def report(device):
    return profile_env(small_cfg(8), device, steps=2, warmup=1)


def test_profile_lists_the_project_kernels_where_and_how_often_they_run(report):
    kernels = {r["name"]: r for r in report["kernels"]}
    for name in PROJECT_KERNELS:
        assert name in kernels, name
        assert kernels[name]["source"].startswith("kernels."), (name, kernels[name]["source"])
    assert kernels["_compute_rewards"]["source"] == "kernels.rewards"
    assert kernels["_compute_rewards"]["launches_per_step"] == 1
    assert kernels["_compute_rewards"]["stages"] == ["_rewards_and_terminations"]
    assert kernels["_compute_pd_torque"]["launches_per_step"] == 4  # once per physics substep
    assert kernels["_compute_pd_torque"]["stages"] == ["_physics"]
    assert any(r["source"] == "mujoco_warp" for r in report["kernels"])  # MuJoCo Warp's own kernels
    # Go2Env.step runs the robot state twice (after physics, and after the resets inside _observe's
    # command stage) and samples the terrain twice (for the terminations, and for the observations):
    # counts and stages read off env.py, which a double-counted or misattributed launch breaks.
    for name in ("_compute_robot_state", "_sample_terrain_heights", "_average_scan_heights"):
        assert kernels[name]["launches_per_step"] == 2, name
        assert kernels[name]["stages"] == ["_rewards_and_terminations", "_observe"], name
    for table in ("kernels", "stages", "sources"):
        assert all(r["share"] >= 0 for r in report[table]), table
    assert [r["name"] for r in report["stages"]] == list(STAGES)
    assert sum(r["ms_per_step"] for r in report["kernels"]) == pytest.approx(report["ms_per_step"])
    # Module loads are counted only where this process loads them (another test may have done it).
    su = report["startup"]
    assert su["s_first_step"] > 0 and su["modules_loaded"] == sum(r["modules"] for r in su["module_loads"])
    text = format_report(report, top=None)
    sections = ("per stage", "per source", "kernels.gim_update", "mujoco_warp", "start-up")
    for name in (*PROJECT_KERNELS, *sections):
        assert name in text, name


def test_profile_config_is_a_tyro_cli():
    import tyro

    cfg = tyro.cli(
        profile_mod.ProfileConfig, args=["--device", "cpu", "--num-envs", "8", "--steps", "3", "--nvtx"]
    )
    assert (cfg.device, cfg.num_envs, cfg.steps, cfg.nvtx) == ("cpu", 8, 3, True)


# --------------------------------------------------------------------------------------------------
# play


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """An untrained gimloco policy: one iteration of train.py on 8 envs and the small grid."""
    return tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt")))


@pytest.fixture(scope="module")
def backend():
    # The project's CPU image has Mesa's software EGL; a machine without any OpenGL backend fails
    # here with the message naming what to install (a skipped rendering test would prove nothing).
    return render_mod.choose_gl_backend()


def test_play_writes_a_video_a_plot_and_a_usd(tmp_path, checkpoint, device, backend, monkeypatch):
    import matplotlib.image
    from PIL import Image
    from pxr import Usd, UsdGeom
    from scipy.spatial.transform import Rotation

    records = []
    monkeypatch.setattr("gimwarp.env.Go2Env", recording_env_class(records))
    plotted = {}
    plot_tracking = play_mod.plot_tracking

    def keep_plot_data(path, times, command, measured, resets, env):
        plotted.update(times=times.copy(), command=command.copy(), measured=measured.copy(), resets=resets)
        plotted["env"] = env
        return plot_tracking(path, times, command, measured, resets, env)

    monkeypatch.setattr(play_mod, "plot_tracking", keep_plot_data)
    steps, every = 6, 2
    cfg = play_mod.PlayConfig(
        checkpoint=checkpoint,
        video=str(tmp_path / "play.gif"),
        plot=str(tmp_path / "tracking.png"),
        usd=str(tmp_path / "traj.usda"),
        num_envs=3,
        render_envs=2,
        steps=steps,
        render_every=every,
        width=64,
        height=48,
        device=device,
        plot_env=1,
    )
    out = play_mod.play(cfg)
    assert out["backend"] == backend in (*render_mod.BACKENDS, os.environ.get("MUJOCO_GL"))
    with Image.open(cfg.video) as gif:
        assert gif.n_frames == 1 + steps // every  # the initial state, then every `every` steps
        assert gif.size == (2 * 64, 48)  # two tiles side by side
        frame = np.asarray(gif.convert("RGB"))
    assert frame.std() > 1.0  # something was drawn
    png = matplotlib.image.imread(cfg.plot)
    assert png.ndim == 3 and png.shape[0] > 100 and png.shape[1] > 100
    (rec,) = records  # one env, driven for `steps` steps
    assert len(rec["base_pos"]) == steps + 1
    pos, quat, done = np.stack(rec["base_pos"]), np.stack(rec["base_quat"]), np.stack(rec["done"])
    command = np.stack([o["policy"][:, :3].cpu().numpy() for o in rec["obs"]]) / rec["command_scale"]
    stage = Usd.Stage.Open(cfg.usd)
    assert stage.GetPrimAtPath("/World/Collision").IsValid()
    for k in range(2):
        base = UsdGeom.Xformable(stage.GetPrimAtPath(f"/World/robot_{k}"))
        translate, orient = base.GetOrderedXformOps()[:2]
        codes = translate.GetAttr().GetTimeSamples()
        assert codes == pytest.approx(list(range(steps + 1)))  # one per policy step, at 50 Hz codes
        # The USD's base pose at time code t is the env's base pose after step t (t = 0: the start).
        usd_pos = np.array([list(translate.Get(t)) for t in codes])
        np.testing.assert_allclose(usd_pos, pos[:, k], atol=1e-6)
        usd_quat = np.array([[*o.GetImaginary(), o.GetReal()] for o in map(orient.Get, codes)])
        np.testing.assert_allclose(np.abs((usd_quat * quat[:, k]).sum(-1)), 1.0, atol=1e-6)  # q and -q alike
        foot = stage.GetPrimAtPath(f"/World/robot_{k}_bodies/FL_foot")
        assert foot.IsValid()
        assert len(UsdGeom.Xformable(foot).GetOrderedXformOps()[0].GetAttr().GetTimeSamples()) == steps + 1
    assert not stage.GetPrimAtPath("/World/robot_2").IsValid()  # only the rendered envs
    assert stage.GetEndTimeCode() == pytest.approx(steps)  # time codes at the 50 Hz policy rate
    assert stage.GetTimeCodesPerSecond() == pytest.approx(1.0 / rec["dt"])
    # The plot: env 1's observed command per step, and its base-frame velocity after the step from
    # the free joint's state (NaN where the step ended the episode; those times are the resets).
    assert plotted["env"] == 1
    np.testing.assert_allclose(plotted["times"], rec["dt"] * np.arange(1, steps + 1), rtol=1e-12)
    np.testing.assert_allclose(plotted["command"], command[:, 1], rtol=1e-6, atol=1e-6)
    qpos, qvel = np.stack(rec["qpos"])[:, 1], np.stack(rec["qvel"])[:, 1]
    v = Rotation.from_quat(qpos[:, 3:7], scalar_first=True).inv().apply(qvel[:, :3])
    want = np.concatenate([v[:, :2], qvel[:, 5:6]], axis=1)
    want[done[:, 1]] = np.nan
    np.testing.assert_allclose(plotted["measured"], want, rtol=1e-5, atol=1e-5)
    assert plotted["resets"] == pytest.approx(list(rec["dt"] * (np.flatnonzero(done[:, 1]) + 1)))
    assert np.abs(want[:, :2]).max() > 1e-3  # the robot moves: the comparison can tell


def test_mp4_is_written_and_reads_back(tmp_path):
    import imageio.v2 as imageio  # a dependency: imageio-ffmpeg ships its own ffmpeg

    frames = [np.full((48, 64, 3), 40 * k, dtype=np.uint8) for k in range(5)]
    path = str(tmp_path / "v.mp4")
    render_mod.write_video(path, frames, fps=25.0)
    read = imageio.mimread(path)
    assert len(read) == 5 and read[0].shape[:2] == (48, 64)


def test_a_missing_gl_backend_fails_clearly(monkeypatch):
    monkeypatch.setattr(render_mod, "_chosen_backend", None)
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    with pytest.raises(RuntimeError, match=r"No OpenGL backend.*libosmesa6"):
        render_mod.choose_gl_backend()


def test_bad_play_flags_fail_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="--video"):
        play_mod.play(play_mod.PlayConfig(checkpoint="none.pt", video=str(tmp_path / "x.avi")))
    with pytest.raises(ValueError, match="--plot-env"):
        play_mod.play(play_mod.PlayConfig(checkpoint="none.pt", num_envs=2, plot_env=2))
    with pytest.raises(ValueError, match="--render-radius"):
        play_mod.play(play_mod.PlayConfig(checkpoint="none.pt", render_radius=0.0))


def test_the_exported_onnx_policy_plays_like_its_checkpoint(tmp_path, checkpoint, device):
    # play --checkpoint policy.onnx runs the exported file (onnxruntime) in the checkpoint's training
    # env (config from gim.json): same robots, same commands, same actions up to float rounding.
    from gimwarp.export import OnnxPolicy, export_checkpoint, load_policy

    onnx_path, _, _ = export_checkpoint(checkpoint, str(tmp_path / "exported"))
    policy, cfg = load_policy(onnx_path)
    _, cfg_pt = load_policy(checkpoint)
    assert isinstance(policy, OnnxPolicy) and cfg == cfg_pt
    runs = [
        play_mod.play(play_mod.PlayConfig(checkpoint=p, num_envs=2, steps=5, device=device))
        for p in (checkpoint, onnx_path)
    ]
    assert runs[1]["mean_abs_vx_error"] == pytest.approx(runs[0]["mean_abs_vx_error"], abs=1e-4)
    lonely = tmp_path / "lonely.onnx"
    lonely.write_bytes((tmp_path / "exported" / "policy.onnx").read_bytes())
    with pytest.raises(ValueError, match=r"gim\.json"):
        load_policy(str(lonely))


def test_the_robot_is_drawn_close_up_in_a_large_scene(backend):
    """The clip planes follow the camera, not the model's extent (which a large terrain inflates:
    the default grid's put the near plane 2.5 m out, in front of the robot)."""
    import mujoco

    from assets import go2

    spec = mujoco.MjSpec.from_file(str(go2.GO2_XML))
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[1, 1, 1], pos=[300, 0, 0])
    mjm = spec.compile()
    assert mjm.stat.extent > 100
    recorder = render_mod.Recorder(mjm, 64, 48, distance=0.8, azimuth=90.0, elevation=-20.0)
    try:
        home = mujoco.MjData(mjm)
        mujoco.mj_resetData(mjm, home)
        standing = home.qpos.copy()
        away = standing.copy()
        away[:3] = (-300.0, 0.0, 0.33)  # the robot out of view
        near = recorder.render(standing, standing[:3]).astype(np.float32)
        empty = recorder.render(away, standing[:3]).astype(np.float32)
    finally:
        recorder.close()
    centre = np.abs(near - empty)[16:32, 22:42].mean()
    assert centre > 20.0, centre  # the robot fills the middle of the frame


def test_the_terrain_window_follows_the_robot(backend):
    """WindowRecorder moves its window of the terrain once the base has gone radius / 4 from the
    window's centre, and then draws what a window made there from scratch draws."""
    import mujoco

    from gimwarp.scene import window_scene
    from terrains.grid import GridConfig, build_grid
    from terrains.mujoco_scene import hfield_window

    grid = build_grid(GridConfig(rows=2, cols=2, border=1.0, resolution=0.1,
                                 proportions={"stairs_up": 0.5, "discrete": 0.5}))  # fmt: skip
    radius, camera = 2.0, dict(distance=1.5, azimuth=90.0, elevation=-30.0)
    start, near, far = np.array([5.0, 5.0, 0.4]), np.array([5.4, 5.3, 0.4]), np.array([8.0, 6.0, 0.4])
    rec = render_mod.WindowRecorder(grid, radius, start, 64, 48, **camera)
    home = mujoco.MjData(rec.mjm)
    mujoco.mj_resetData(rec.mjm, home)

    def at(xyz):
        q = home.qpos.copy()
        q[:3] = xyz
        return q

    try:
        rec.render(at(start), start)
        rec.render(at(near), near)
        assert rec.moves == 0  # within radius / 4
        moved = rec.render(at(far), far).astype(np.float32)
        assert rec.moves == 1
        np.testing.assert_allclose(rec.centre, [8.0, 6.0], atol=1e-9)  # on a sample: 0.1 m grid
    finally:
        rec.close()
    fresh, stale = (
        render_mod.Recorder(
            window_scene(grid, hfield_window(grid, x, y, radius)), 64, 48, **camera, haze=rec.haze
        )
        for x, y in ((8, 6), (5, 5))
    )
    try:
        want = fresh.render(at(far), far).astype(np.float32)
        unmoved = stale.render(at(far), far).astype(np.float32)
    finally:
        fresh.close()
        stale.close()
    assert np.abs(moved - want).max() == 0.0
    assert np.abs(unmoved - want).mean() > 5.0  # the test can tell: the old window lies elsewhere


def test_the_haze_hides_the_window_edge_and_not_the_robot(backend):
    """Where the view lies farther than the haze's end (the ground past 3/4 of the window's radius,
    the sky) WindowRecorder draws the haze's colour; nearer than its start (the robot) it draws the
    pixels of a Recorder without the haze. Depths from MuJoCo's depth rendering of the same view."""
    import mujoco

    from gimwarp.scene import HAZE_RGB
    from terrains.grid import GridConfig, build_grid

    grid = build_grid(GridConfig(rows=2, cols=2, border=1.0, resolution=0.1,
                                 proportions={"stairs_up": 0.5, "discrete": 0.5}))  # fmt: skip
    camera = dict(distance=1.0, azimuth=90.0, elevation=-10.0)  # the top of the view passes the edge
    base = np.array([5.0, 5.0, float(grid.height_at(np.array([5.0]), np.array([5.0]))[0]) + 0.33])
    hazy = render_mod.WindowRecorder(grid, 4.0, base, 64, 48, **camera)
    assert hazy.haze == (2.0, 3.0)  # 1 m past the robot; 3/4 of the radius
    bare = render_mod.Recorder(hazy.mjm, 64, 48, **camera)
    home = mujoco.MjData(hazy.mjm)
    mujoco.mj_resetData(hazy.mjm, home)
    q = home.qpos.copy()
    q[:3] = base
    try:
        with_haze = hazy.render(q, base).astype(np.float32)
        without = bare.render(q, base).astype(np.float32)
        bare.renderer.enable_depth_rendering()
        depth = bare.renderer.render()  # the scene bare.render just updated, m along the view axis
    finally:
        hazy.close()
        bare.close()
    # Pixels whose 3 x 3 neighbourhood lies wholly on one side: an edge pixel's colour blends the
    # samples of both sides (the renderer's multisampling), its depth is one of them.
    pad = np.pad(depth, 1, mode="edge")
    shifted = [pad[i : i + depth.shape[0], j : j + depth.shape[1]] for i in range(3) for j in range(3)]
    near, far = np.max(shifted, axis=0) < hazy.haze[0], np.min(shifted, axis=0) > hazy.haze[1]
    assert near.sum() > 50 and far.sum() > 50  # the robot, and the ground and sky past the edge
    np.testing.assert_array_less(np.abs(with_haze - without)[near], 1.5)
    off_haze = np.abs(with_haze - 255.0 * np.asarray(HAZE_RGB)).max(axis=-1)
    assert off_haze[far].max() <= 2.0, off_haze[far].max()
    bare_off = np.abs(without - 255.0 * np.asarray(HAZE_RGB)).max(axis=-1)
    assert bare_off[far].mean() > 10.0  # the test can tell: unhazed, that ground and sky differ
