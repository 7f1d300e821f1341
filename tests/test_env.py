"""The Go2 env end to end on Warp's CPU device: standing, zero-copy views, determinism, robustness,
rsl-rl's runner, and config validation."""

import dataclasses
import math

import numpy as np
import pytest
import torch
import warp as wp

from gimwarp.config import EnvConfig, replace
from gimwarp.env import OBS_GROUPS, Go2Env
from terrains.grid import GridConfig

SMALL_GRID = GridConfig(
    rows=2,
    cols=3,
    border=2.0,
    resolution=0.1,
    proportions={"flat": 0.34, "slope_up": 0.33, "rough_slope": 0.33},
)


def small_cfg(num_envs=8, **changes) -> EnvConfig:
    cfg = EnvConfig(num_envs=num_envs)
    cfg = replace(cfg, **{"terrain.grid": SMALL_GRID})
    return replace(cfg, **changes)


def quiet_flat_cfg(num_envs=6, nominal=True) -> EnvConfig:
    """Flat ground, no disturbances or noise, starting at the default pose and at rest; with
    `nominal` also the nominal robot (no friction, payload, COM or gain randomisation)."""
    fixed = {
        "domain_rand.friction": (0.8, 0.8),
        "domain_rand.payload": (0.0, 0.0),
        "domain_rand.com_offset": (0.0, 0.0),
        "domain_rand.kp_factor": (1.0, 1.0),
        "domain_rand.kd_factor": (1.0, 1.0),
        "domain_rand.motor_strength": (1.0, 1.0),
    }
    return small_cfg(
        num_envs,
        **(fixed if nominal else {}),
        **{
            "terrain.kind": "flat",
            "domain_rand.push_interval_s": 0.0,
            "domain_rand.force_max": 0.0,
            "domain_rand.max_delay_substeps": 0,
            "init.joint_pos_scale": (1.0, 1.0),
            "init.vel_range": 0.0,
            "init.random_episode_start": False,
            "observations.add_noise": False,
        },
    )


@pytest.mark.parametrize("nominal", [True, False])
def test_zero_action_rollout_keeps_the_robot_standing(device, nominal):
    env = Go2Env(quiet_flat_cfg(nominal=nominal), device=device)
    zero = torch.zeros((env.num_envs, 12), device=env.device)
    any_done = torch.zeros(env.num_envs, dtype=torch.bool)
    for _ in range(100):  # 2 s
        _, reward, done, _ = env.step(zero)
        any_done |= done.cpu().bool()
    assert not any_done.any()
    z = env.base_pos.numpy()[:, 2] - env.terrain_height.numpy()
    g = env.projected_gravity.numpy()
    assert torch.isfinite(reward).all()
    if nominal:  # the nominal Go2 stands at its measured height (assets/go2), upright
        np.testing.assert_allclose(z, 0.265, atol=0.01)
        assert np.all(g[:, 2] < -np.cos(np.radians(2)))
    else:  # low friction, payload and a shifted COM let the legs splay and lean: still standing
        assert np.all(z > 0.15)
        assert np.all(g[:, 2] < -np.cos(np.radians(20)))


def test_observation_groups_are_zero_copy_views(device):
    env = Go2Env(small_cfg(4), device=device)
    obs = env.get_observations()
    assert set(obs.keys()) == set(OBS_GROUPS)
    assert obs["policy"].shape == (4, 45) and obs["critic"].shape == (4, 238)
    assert obs["gim"].shape == (4, 450) and obs["history"].shape == (4, 270)
    assert obs["estimator_target"].shape == (4, 45)
    pairs = {
        "policy": env.actor_obs,
        "critic": env.critic_obs,
        "history": env.history,
        "estimator_target": env.estimator_target,
    }
    for name, arr in pairs.items():
        assert obs[name].data_ptr() == arr.ptr, name
    before = obs["policy"].clone()
    obs2, reward, done, extras = env.step(torch.zeros((4, 12), device=env.device))
    for name, arr in pairs.items():  # the step returns the same views, rewritten in place
        assert obs2[name].data_ptr() == arr.ptr, name
    assert obs2["gim"].data_ptr() == env.gim.state.data_ptr() == obs["gim"].data_ptr()
    assert not torch.equal(obs["policy"], before)  # the same view now holds the new observation
    assert reward.data_ptr() == env.reward.ptr and done.data_ptr() == env.done.ptr
    assert extras["time_outs"].data_ptr() == env.time_out.ptr
    # the history's newest slot and the GIM state follow the actor observation: the GIM state
    # of a window-T observer is sum_i A^i B o_{t-i}, so with the history's 6 newest frames (T = 6,
    # nothing older than the start's held observation) it is the window sum over them
    torch.testing.assert_close(obs["history"][:, :45], obs["policy"])
    W = torch.from_numpy(env.gim.weights.numpy()).to(obs["policy"])  # (dim, T)
    dim, T = W.shape
    frames = obs["history"].reshape(4, -1, 45)[:, :T]  # newest first
    expected = torch.einsum("ja,nac->ncj", W, frames).reshape(4, 45 * dim)
    torch.testing.assert_close(obs["gim"], expected, rtol=1e-5, atol=1e-5)


def _rollout(seed, device, steps=15):
    env = Go2Env(small_cfg(5, seed=seed), device=device)
    gen = torch.Generator().manual_seed(0)
    out = []
    for _ in range(steps):
        a = torch.rand((5, 12), generator=gen) * 2 - 1
        obs, reward, done, _ = env.step(a.to(env.device))
        out.append(
            torch.cat([obs["policy"], obs["critic"], obs["gim"], reward[:, None], done[:, None]], 1).cpu()
        )
    return torch.stack(out)


def test_deterministic_for_a_seed(device):
    a, b, c = _rollout(3, device), _rollout(3, device), _rollout(4, device)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("collision", ["project", "guard"])
def test_an_env_is_freed_with_its_last_reference(device, collision):
    """No reference cycle holds an env (a contact callback on its model closed over it once): its
    device buffers go when the caller drops it, not at the garbage collector's next full pass, so
    gimwarp.evaluate's env per Table I cell does not pile up on a GPU."""
    import gc
    import weakref

    sim = {"sim.project_hfield_collision": collision == "project", "sim.guard_hfield_contacts": True}
    env = Go2Env(small_cfg(2, **sim), device=device)
    env.step(torch.zeros((2, 12), device=env.device))
    gone = weakref.ref(env)
    gc.disable()  # so that only reference counting can free it
    try:
        del env
        assert gone() is None
    finally:
        gc.enable()


def test_diverged_state_resets_only_that_env_and_is_counted(device):
    env = Go2Env(small_cfg(4, **{"init.random_episode_start": False}), device=device)
    zero = torch.zeros((4, 12), device=env.device)
    env.step(zero)
    qvel = wp.to_torch(env.d.qvel)
    qvel[2, 8] = float("nan")
    _, reward, done, _ = env.step(zero)
    assert done.tolist() == [0, 0, 1, 0]
    assert env.counters.numpy()[0] == 1
    for group in ("policy", "critic", "gim", "history"):
        assert torch.isfinite(env.obs[group]).all(), group
    assert np.isfinite(env.d.qvel.numpy()).all()
    # What reaches PPO and the logs stays finite: the NaN step's reward is 0 and its estimator
    # target (the transition's regression label) is finite.
    assert reward[2].item() == 0.0 and torch.isfinite(reward).all()
    assert np.isfinite(env.estimator_target.numpy()).all()
    assert np.isfinite(env.episode_sums.numpy()).all()
    log = env.episode_log()
    assert log["Robustness/diverged_resets"].item() == 1
    sampled = log.pop("Curriculum/command_score_reset_step")
    assert torch.isnan(sampled)  # NaN by design: no episode-length multiple among these few steps
    for key, value in log.items():
        assert torch.isfinite(value).all(), key


def test_log_reports_the_peak_capacity_use(device):
    env = Go2Env(small_cfg(6), device=device)
    env.episode_log()  # start a fresh interval
    gen = torch.Generator(device=env.device).manual_seed(0)
    rows, contacts = 0, 0
    for _ in range(5):
        env.step(torch.rand((6, 12), generator=gen, device=env.device) * 2 - 1)
        rows = max(rows, int(env.d.nefc.numpy().max()))
        contacts = max(contacts, int(env.d.nacon.numpy()[0]))
    log = env.episode_log()
    assert rows > 0 and log["Capacity/peak_constraint_rows_per_world"].item() == rows
    assert log["Capacity/peak_contacts_per_env"].item() == pytest.approx(contacts / 6)
    assert env.episode_log()["Capacity/peak_constraint_rows_per_world"].item() == 0  # per interval


def test_mujoco_warp_overflow_resets_the_env(device):
    import mujoco_warp as mjw

    env = Go2Env(small_cfg(4, **{"init.random_episode_start": False}), device=device)
    zero = torch.zeros((4, 12), device=env.device)
    env.step(zero)
    # MuJoCo Warp raises these sticky bits during a step whose constraints did not fit.
    flags = wp.to_torch(env.d.overflow)
    flags[1] = int(mjw.OverflowType.NEFC)
    _, _, done, _ = env.step(zero)
    assert done.tolist() == [0, 1, 0, 0]
    assert env.counters.numpy()[1] == 1
    assert env.d.overflow.numpy()[1] == 0


def test_time_outs_are_reported_for_bootstrapping(device):
    env = Go2Env(replace(quiet_flat_cfg(3), episode_length_s=0.2), device=device)  # 10 steps
    zero = torch.zeros((3, 12), device=env.device)
    for i in range(10):
        _, _, done, extras = env.step(zero)
        if i < 9:
            assert not done.any()
    assert done.tolist() == [1, 1, 1] and extras["time_outs"].tolist() == [1, 1, 1]
    assert env.episode_step.numpy().tolist() == [0, 0, 0]


def test_base_height_is_measured_from_the_mean_of_the_height_scan(device):
    """On stairs the ground of the base-height reward is the scan's mean (legged_gym, HIMloco), not
    the one point under the base, which jumps by a riser at each edge."""
    stairs = dataclasses.replace(SMALL_GRID, proportions={"stairs_up": 0.5, "stairs_down": 0.5}, cols=2)
    cfg = small_cfg(
        8,
        **{
            "terrain.grid": stairs,
            "init.xy_range": 3.5,  # over the treads, not the flat platform at the tile centre
            "rewards.weights": {"base_height": -1.0},
            "rewards.only_positive_rewards": False,
        },
    )
    env = Go2Env(cfg, device=device)
    _, reward, done, _ = env.step(torch.zeros((8, 12), device=env.device))
    base_z = env.base_pos.numpy()[:, 2]
    mean = env.scan_heights.numpy().mean(axis=1)  # the same base positions where no env was reset
    target = cfg.rewards.base_height_target
    expected = -1.0 * env.dt * (base_z - mean - target) ** 2
    kept = done.cpu().numpy() == 0
    assert kept.sum() >= 6
    np.testing.assert_allclose(reward.cpu().numpy()[kept], expected[kept], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(env.terrain_mean.numpy()[kept], mean[kept], atol=1e-5)
    # the test tells the two grounds apart: some base is over a tread whose height is off the mean
    assert np.max(np.abs(mean - env.terrain_height.numpy())[kept]) > 0.02


def test_rsl_rl_runner_takes_steps_with_the_env(device, tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    env = Go2Env(small_cfg(8), device=device)
    train_cfg = {
        "num_steps_per_env": 4,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {"class_name": "gimwarp.ppo:GIMPPO", "num_learning_epochs": 1, "num_mini_batches": 2},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [32],
            "activation": "elu",
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [32], "activation": "elu"},
    }
    env.log_interval = 4
    runner = OnPolicyRunner(env, train_cfg, log_dir=str(tmp_path), device=str(env.device))
    initial = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    runner.learn(num_learning_iterations=2)
    assert runner.current_learning_iteration == 1
    trained = runner.alg.actor.state_dict()
    assert all(torch.isfinite(v).all() for v in trained.values())
    assert any(not torch.equal(v, initial[k]) for k, v in trained.items())  # the updates reached it
    # rsl-rl's end-of-run checkpoint holds the trained actor
    saved = torch.load(tmp_path / "model_1.pt", weights_only=False)["actor_state_dict"]
    assert saved.keys() == trained.keys() and all(torch.equal(saved[k], trained[k]) for k in saved)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"sim.decimation": 0}, "sim.decimation"),
        ({"terrain.kind": "lava"}, "terrain.kind"),
        (
            {"terrain.grid": dataclasses.replace(SMALL_GRID, proportions={"volcano": 1.0})},
            "terrain.grid.proportions",
        ),
        ({"observations.dof_vel_scale": -1.0}, "observations.dof_vel_scale"),
        ({"rewards.weights": {"speed": 1.0}}, "rewards.weights"),
        ({"commands.lin_vel_x": (1.0, -1.0)}, "commands.lin_vel_x"),
        ({"domain_rand.max_delay_substeps": 9}, "domain_rand.max_delay_substeps"),
        ({"observations.gim_reset_mode": "forget"}, "observations.gim_reset_mode"),
    ],
)
def test_bad_config_is_rejected_before_any_device_work(changes, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        Go2Env(replace(small_cfg(4), **changes), device="cpu")


def test_every_env_starts_with_a_fresh_command(device):
    env = Go2Env(small_cfg(64), device=device)  # random episode starts, heading mode
    target = env.heading_target.numpy()
    assert np.all(target != 0.0)  # drawn for every env, not only those whose timer hit zero
    cmd = env.command.numpy()
    assert np.count_nonzero(np.abs(cmd[:, :2]).sum(1)) > 32  # most xy commands are above the 0.2 cut


def test_tracking_scores_cover_every_step_even_when_no_episode_ends(device):
    env = Go2Env(quiet_flat_cfg(4), device=device)
    env.log_interval = 10
    zero = torch.zeros((4, 12), device=env.device)
    scores = []
    for _ in range(10):
        _, _, done, extras = env.step(zero)
        # no reset and no xy resample in these steps: the state the reward kernel saw is this one
        err = env.command.numpy()[:, :2] - env.base_lin_vel.numpy()[:, :2]
        scores.append(np.exp(-np.sum(err * err, axis=1) / 0.25))
    assert not done.any() and "log" in extras
    log = extras["log"]
    assert log["Episode/finished"].item() == 0
    np.testing.assert_allclose(log["Metrics/NLTS"].item(), np.mean(scores), rtol=1e-4)


def test_the_command_curriculum_score_is_logged_as_the_rule_reads_it(device):
    """Curriculum/command_score: the finished episodes' linear tracking reward over its maximum for
    the full episode, the number compared with commands.curriculum_threshold; NaN in an interval in
    which no episode ended (the rule then reads 0)."""
    from kernels import rewards

    env = Go2Env(small_cfg(4), device=device)
    assert math.isnan(env.episode_log()["Curriculum/command_score"].item())  # nothing finished yet
    lin = rewards.REWARD_TERMS.index("tracking_lin_vel")
    scale = float(env.reward_scales_np[lin])
    sums = np.zeros(rewards.NUM_TERMS, np.float32)
    sums[lin] = 0.7 * scale * env.max_episode_length * 3  # three episodes, 70 % of the full score
    env.log_sums.assign(sums)
    env.log_counts.assign(np.array([3, 0], np.int32))
    env.reset_step_sample.assign(np.array([0.9 + 0.5, 2.0], np.float32))  # two episodes at a multiple
    log = env.episode_log()
    assert log["Curriculum/command_score"].item() == pytest.approx(0.7, rel=1e-5)
    assert env.mean_tracking.numpy()[0] == pytest.approx(0.7, rel=1e-5)  # what the rule compared
    assert log["Curriculum/command_score_reset_step"].item() == pytest.approx(0.7, rel=1e-5)
    assert math.isnan(env.episode_log()["Curriculum/command_score_reset_step"].item())  # cleared


def test_the_reset_step_sample_is_the_finished_episodes_at_the_episode_length(device):
    """The env accumulates legged_gym's sample at the step that completes an episode length (the
    10th, 20th, ...): the episodes that ended there (time-outs staggered by the random initial
    lengths) with their normalised linear tracking sums, read here from the log accumulators'
    growth at that step; nothing from the other steps."""
    from kernels import rewards

    cfg = small_cfg(16, **{"terrain.kind": "flat", "episode_length_s": 0.2})  # 10 env steps
    assert cfg.init.random_episode_start  # the first time-outs spread over the 10 steps
    env = Go2Env(cfg, device=device)
    assert env.max_episode_length == 10 and env.command_curriculum_on
    env.log_interval = 1000  # no log in between: the accumulators only grow
    lin = rewards.REWARD_TERMS.index("tracking_lin_vel")
    inv = 1.0 / (float(env.reward_scales_np[lin]) * env.max_episode_length)
    zero = torch.zeros((16, 12), device=env.device)
    expected, ended = np.zeros(2), 0
    for _ in range(25):
        step = int(env.step_count.numpy()[0])
        sums, counts = env.log_sums.numpy()[lin], env.log_counts.numpy()[0]
        env.step(zero)
        finished = env.log_counts.numpy()[0] - counts
        ended += finished
        if (step + 1) % 10 == 0:
            expected += [inv * (env.log_sums.numpy()[lin] - sums), finished]
    assert expected[1] > 0 and ended > expected[1]  # some at the sampled steps, more at others
    np.testing.assert_allclose(env.reset_step_sample.numpy(), expected, rtol=1e-4)


def test_curriculum_state_restarts_every_env_at_its_saved_level(device):
    env = Go2Env(small_cfg(6), device=device)
    env.step(torch.zeros((6, 12), device=env.device))
    state = env.curriculum_state_dict()
    state["terrain_level"] = np.array([1, 0, 1, 1, 0, 1], dtype=np.int32)
    state["lin_x_range"] = np.array([-1.4, 1.4], dtype=np.float32)
    state["iteration"] = np.array([7], dtype=np.int32)
    state["last_increase"] = np.array([3], dtype=np.int32)
    state["step_count"] = np.array([40], dtype=np.int32)
    env.load_curriculum_state_dict(state)
    for k, v in state.items():
        if k != "step_count":
            np.testing.assert_array_equal(getattr(env, k).numpy(), v, err_msg=k)
    # the draw counter goes on from the saved one (the fresh start takes one count of it)
    np.testing.assert_array_equal(env.step_count.numpy(), [41])
    # Every env stands on the tile of its level (row) and terrain type (column), at rest.
    origins = env.scene.tile_origins[state["terrain_level"], env.terrain_type.numpy()]
    np.testing.assert_allclose(env.env_origin.numpy(), origins, atol=1e-5)
    half_tile = 0.5 * min(env.cfg.terrain.grid.tile_size)
    offset = env.base_pos.numpy()[:, :2] - origins[:, :2]
    assert (np.abs(offset) < half_tile).all()
    assert env.log_counts.numpy().sum() == 0 and env.counters.numpy().sum() == 0
    env.step(torch.zeros((6, 12), device=env.device))
    assert torch.isfinite(env.episode_log()["Metrics/NLTS"])


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("terrain_level", np.zeros(5, dtype=np.int32), "shape"),
        ("terrain_level", np.full(4, 2, dtype=np.int32), "levels 0..1"),
        ("lin_x_range", None, "missing 'lin_x_range'"),
    ],
)
def test_bad_curriculum_state_is_rejected(device, key, value, message):
    env = Go2Env(small_cfg(4), device=device)
    state = env.curriculum_state_dict()
    if value is None:
        del state[key]
    else:
        state[key] = value
    with pytest.raises(ValueError, match=message):
        env.load_curriculum_state_dict(state)


def test_first_episodes_are_given_the_rest_of_an_episode(device):
    env = Go2Env(small_cfg(6), device=device)
    start = env.episode_step.numpy()
    assert np.unique(start).size > 1  # random episode start
    np.testing.assert_allclose(
        env.episode_given_s.numpy(), (env.max_episode_length - start) * env.dt, rtol=1e-6
    )
    whole = Go2Env(small_cfg(6, **{"init.random_episode_start": False}), device=device)
    np.testing.assert_allclose(whole.episode_given_s.numpy(), whole.cfg.episode_length_s)


def test_gim_dt_reaches_the_observer_and_the_export(device):
    """observations.gim_dt discretises the filter (GIM.md: lambda, m, T and dt are configuration)."""
    from gimwarp.export import deployment_info
    from gimwarp.train_config import TrainConfig, rsl_rl_config
    from kernels.gim import gim_matrices, window_weights

    env = Go2Env(small_cfg(2, **{"observations.gim_dt": 0.5}), device=device)
    expected = window_weights(*gim_matrices(10, -0.3, 0.5)[2:], 6)
    np.testing.assert_allclose(env.gim.weights.numpy(), expected, rtol=1e-6)
    cfg = replace(TrainConfig(), **{"env.observations.gim_dt": 0.5})
    info = deployment_info(cfg, rsl_rl_config(cfg))
    assert info["gim"]["dt"] == 0.5
    np.testing.assert_allclose(np.array(info["gim"]["W"]), expected, rtol=1e-12)


def _feet_in_the_ground(device, n: int, depth: float) -> Go2Env:
    """n robots on the small grid's level 1 (slopes and rough ground), every base lowered until its
    lowest foot sphere is `depth` inside the terrain, at rest, on MuJoCo Warp's guarded collision."""
    import mujoco

    from assets import go2

    cfg = small_cfg(n, **{"init.random_episode_start": False, "sim.project_hfield_collision": False})
    env = Go2Env(cfg, device=device)
    state = env.curriculum_state_dict()
    state["terrain_level"] = np.ones(n, np.int32)
    env.load_curriculum_state_dict(state)
    m, grid = env.mjm, env.scene.grid
    feet = [m.geom(name).id for name in go2.FOOT_GEOMS]
    radius = float(m.geom_size[feet[0], 0])
    qpos, data = env.d.qpos.numpy().astype(np.float64), mujoco.MjData(m)
    for e in range(env.num_envs):
        data.qpos[:] = qpos[e]
        mujoco.mj_kinematics(m, data)
        p = data.geom_xpos[feet]
        qpos[e, 2] -= (p[:, 2] - radius - grid.height_at(p[:, 0], p[:, 1])).min() + depth
    env.d.qpos.assign(qpos.astype(np.float32))
    env.d.qvel.zero_()
    return env


def test_heightfield_guard_runs_in_the_step_and_is_logged(device):
    """Feet 4 cm into sloped and rough ground: MuJoCo Warp's collision returns contacts deeper than
    any prism allows (tests/test_hfield_contacts.py has the geometry); the env's guard rebuilds
    them inside the physics step, counts them and logs the count per interval."""
    n = 8
    env = _feet_in_the_ground(device, n, 0.04)
    env.step(torch.zeros((n, 12), device=env.device))
    rebuilt = int(env.hfield_faults.numpy()[0])
    assert rebuilt > 0
    assert env.episode_log()["Robustness/hfield_contacts_rebuilt"].item() == rebuilt
    assert env.episode_log()["Robustness/hfield_contacts_rebuilt"].item() == 0  # per interval

    off = Go2Env(
        small_cfg(2, **{"sim.guard_hfield_contacts": False, "sim.project_hfield_collision": False}),
        device=device,
    )
    assert off.m.callback.contactfilter is None
    off.mjm.geom_margin[off.mjm.geom("FL_foot").id] = 0.01
    with pytest.raises(ValueError, match="geom_margin"):
        off._install_hfield_guard()


def _deepest_per_pair(worlds: np.ndarray, pairs: np.ndarray, depth: np.ndarray, terrain: int) -> dict:
    """Deepest contact per (world, robot geom) of contacts with the terrain geom."""
    robot = np.where(pairs[:, 0] == terrain, pairs[:, 1], pairs[:, 0])
    out: dict[tuple[int, int], float] = {}
    for w, g, x in zip(worlds.tolist(), robot.tolist(), depth.tolist(), strict=True):
        out[(w, g)] = max(out.get((w, g), -np.inf), x)
    return out


def test_heightfield_guard_matches_c_mujoco_on_the_env_terrain(device):
    """The env's own model and terrain, robots with their feet 4 cm into slopes and rough ground:
    without the guard MuJoCo Warp has foot or leg contacts centimetres deeper than C MuJoCo's for
    the same geom pair; with it, no active contact is deeper than C's deepest by more than the
    guard's tolerance."""
    import mujoco
    import mujoco_warp as mjw

    from kernels.hfield_contacts import TOLERANCE

    n = 8
    env = _feet_in_the_ground(device, n, 0.04)
    qpos = env.d.qpos.numpy().astype(np.float64)
    terrain = env.scene.terrain_geom
    c_deepest: dict[tuple[int, int], float] = {}
    data = mujoco.MjData(env.mjm)
    for e in range(n):
        data.qpos[:] = qpos[e]
        mujoco.mj_forward(env.mjm, data)
        c = data.contact
        c_deepest.update(_deepest_per_pair(np.full(data.ncon, e), c.geom, -c.dist, terrain))

    def mjw_deepest(guard) -> dict:
        env.m.callback.contactfilter = guard
        mjw.forward(env.m, env.d)
        k = int(env.d.nacon.numpy()[0])
        on = (env.d.contact.type.numpy()[:k] & 1) > 0
        c = env.d.contact
        return _deepest_per_pair(
            c.worldid.numpy()[:k][on], c.geom.numpy()[:k][on], -c.dist.numpy()[:k][on], terrain
        )

    guard = env.m.callback.contactfilter
    raw, fixed = mjw_deepest(None), mjw_deepest(guard)
    excess_raw = max(raw[p] - c_deepest.get(p, 0.0) for p in raw)
    excess_fixed = max(fixed[p] - c_deepest.get(p, 0.0) for p in fixed)
    assert excess_raw > 0.01, excess_raw
    assert excess_fixed <= TOLERANCE, excess_fixed


def test_env_state_from_before_the_guard_loads(device):
    """A checkpoint's env state written before the guard's counter existed resumes (counter 0)."""
    env = Go2Env(small_cfg(2), device=device)
    env.step(torch.zeros((2, 12), device=env.device))
    state = env.state_dict()
    del state["hfield_faults"]
    env.hfield_faults.fill_(7)
    env.load_state_dict(state)
    assert int(env.hfield_faults.numpy()[0]) == 0
