"""Configuration of the locomotion environment: nested dataclasses, one docstring per field.

Defaults are the published HIMloco / legged_gym settings (docs/RECIPE.md) unless a field's docstring
gives the reason for a deviation. `validate(cfg)` checks everything before any device work starts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

from assets import go2
from terrains.grid import TYPE_NAMES, GridConfig


@dataclass
class SimConfig:
    """MuJoCo Warp sizing and the robot's optional collision geoms."""

    decimation: int = 4
    """Physics steps (dt 0.005 s from the MJCF) per policy step: 50 Hz policy."""
    nconmax: int = 24
    """Contact slots per world. A Go2 on rough ground makes 4-8 (feet and, on stairs, some prisms
    twice); 24 leaves room for falls. Overflow is detected and the affected envs reset."""
    njmax: int = 160
    """Constraint rows per world (a pyramidal contact of condim 3 takes 4, joint limits 1 each)."""
    leg_collisions: bool = True
    """Let the thigh/calf capsules collide with the terrain (knees on stair edges; they also feed
    the collision penalty). Off is faster, but a folded leg then sinks through the ground: 64 randomised
    robots under zero actions on flat ground fell 57 times in 2 s instead of 16 (CPU)."""
    guard_hfield_contacts: bool = True
    """Rebuild the foot and leg contacts with the terrain that MuJoCo Warp's heightfield collision
    returns deeper than any of the terrain's prisms allows (metres, for a foot whose centre is near
    or under the surface: scripts/repro_mjw_hfield_depth.py) as C MuJoCo's contact for the deepest
    prism (kernels/hfield_contacts.py, a contactfilter callback inside every physics step). Counted
    in Robustness/hfield_contacts_rebuilt. Off: such a contact fires the foot out of the ground and
    the env diverges."""
    project_hfield_collision: bool = True
    """Collide the feet and leg capsules with the terrain by the project's closed-form prism
    contacts (kernels/hfield_collision.py: C MuJoCo's contacts, the 4 deepest per pair) instead of
    MuJoCo Warp's GJK/EPA heightfield collision; the guard is then not needed and not installed.
    On by default: on an H100 at 4096 envs it ran 0.79 of raw physics against the guard's 0.66
    (gimwarp.bench, 100 env steps, commit 299cb5b, NOTES.md "H100 figures, session 9"), and a CPU
    grid run learned the same course as the guarded env (NOTES.md "Does the project collision learn
    like the guarded env?"). Off: MuJoCo Warp's collision, guarded by guard_hfield_contacts."""
    compile_workers: int | None = None
    """Threads that compile the Warp modules of the first reset and step in parallel when the env
    is built (gimwarp.precompile); 1: Warp's own one-at-a-time compile at each module's first
    launch. None: one per CPU core for a CUDA device (NVRTC), 1 for Warp's CPU device. On the 2-core
    CPU, two threads cut a cold start-up from 46.8 to 32.9 s (`python -m gimwarp.bench --device cpu
    --num-envs 4 --compile-workers 1|2`, commit 454956e), but with a warm cache the recording pass
    costs ~0.4 s per env built, which the test suite's many small envs would pay for nothing."""


TERRAIN_KINDS = ("grid", "flat")
"""TerrainConfig.kind's values."""


@dataclass
class TerrainConfig:
    """Which ground the robots walk on, and the terrain-level curriculum."""

    kind: str = "grid"
    """"grid" (the curriculum grid below) or "flat" (one flat heightfield tile)."""
    grid: GridConfig = field(default_factory=GridConfig)
    """The curriculum grid (rows = difficulty levels, columns = tile types)."""
    curriculum: bool = True
    """Move envs up/down the difficulty rows on reset (legged_gym's rule)."""
    max_init_level: int = 5
    """Start levels drawn from U{0..max_init_level} (clipped to the number of rows)."""
    fixed_level: int | None = None
    """Start every env on this row instead (None: drawn as above with the curriculum, over all
    rows without it). Table I's evaluation puts every robot on the middle one of three rows of
    the same tiles, so that a robot walking off its tile reaches the same terrain, not the border."""
    friction: float = 1.0
    """Terrain geom friction; foot geoms have priority, so their randomised friction is used."""


@dataclass
class ControlConfig:
    """PD control at the physics rate."""

    action_scale: float = 0.25
    """Radians of joint target per unit action."""
    kp: float = go2.KP
    """Nominal stiffness, N m / rad."""
    kd: float = go2.KD
    """Nominal damping, N m s / rad."""
    clip_actions: float = 100.0
    """Actions are clipped to +/- this before use."""


@dataclass
class CommandConfig:
    """Velocity commands and their curriculum."""

    resampling_time_s: float = 10.0
    """Seconds between command resamples in training (also resampled at reset)."""
    heading_command: bool = True
    """Sample a heading and steer wz = clip(heading_stiffness * heading error, +/- wz_limit)."""
    heading_stiffness: float = 0.5
    """Gain of the heading controller, 1/s."""
    wz_limit: float = 2.0
    """Clip of the heading-mode yaw-rate command, rad/s."""
    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    """Base range of the forward command, m/s."""
    lin_vel_y: tuple[float, float] = (-1.0, 1.0)
    """Range of the lateral command, m/s."""
    ang_vel_z: tuple[float, float] = (-1.0, 1.0)
    """Range of the yaw-rate command when heading_command is off, rad/s."""
    small_command_threshold: float = 0.2
    """|cmd_xy| at or below this is set to zero (stand-still commands)."""
    curriculum: bool = True
    """Widen the forward range by `curriculum_step` when tracking is good (paper's rule)."""
    curriculum_step: float = 0.2
    """Widening per increase, m/s (HIMloco)."""
    max_lin_vel_x: float = 2.0
    """Upper bound of the widened forward range, m/s."""
    curriculum_threshold: float = 0.8
    """Widen only when the mean linear tracking reward exceeds this fraction of its maximum."""
    curriculum_min_iterations: int = 200
    """... and at least this many learning iterations have passed since the last increase."""
    wide_fraction: float = 0.2
    """Share of envs that sample the forward command from the widened range (HIMloco)."""


@dataclass
class ObservationConfig:
    """Observation scales, noise, history and the GIM encoding."""

    lin_vel_scale: float = 2.0
    """Base linear velocity scale (critic and estimator targets)."""
    ang_vel_scale: float = 0.25
    """Base angular velocity scale."""
    dof_pos_scale: float = 1.0
    """Joint position (minus default) scale."""
    dof_vel_scale: float = 0.05
    """Joint velocity scale."""
    command_scale: tuple[float, float, float] = (2.0, 2.0, 0.25)
    """Scales of (vx, vy, wz) commands."""
    height_scale: float = 5.0
    """Scale of the critic's height scan, after clip(base_z - 0.5 - h, -1, 1)."""
    force_scale: float = 0.1
    """Scale of the disturbance force (N) in the critic's observation, so +/-30 N reads +/-3
    (RECIPE gives no scale; unscaled forces would dwarf every other critic input)."""
    add_noise: bool = True
    """Add uniform noise to the actor observation (the critic sees the noiseless one)."""
    noise_level: float = 1.0
    """Multiplier of every noise amplitude."""
    noise_ang_vel: float = 0.05
    """Noise amplitude (after scaling) of the base angular velocity."""
    noise_gravity: float = 0.05
    """Noise amplitude of the projected gravity."""
    noise_dof_pos: float = 0.01
    """Noise amplitude of the joint positions."""
    noise_dof_vel: float = 0.075
    """Noise amplitude (after scaling) of the joint velocities."""
    clip: float = 100.0
    """Observations are clipped to +/- this."""
    history_length: int = 6
    """Steps in the stacked history (HIMloco's estimator input: 6 x 45 = 270, newest first)."""
    gim_dim: int = 10
    """GIM state dimension per channel (paper: 10)."""
    gim_eigenvalue: float = -0.3
    """Eigenvalue of F, per policy step (paper: -0.3)."""
    gim_window: int | None = 6
    """Finite window T in policy steps (paper: 6); None = infinite-horizon GIM."""
    gim_dt: float = 1.0
    """Discretisation step of the GIM filter in GIM.md's time unit (1 = one policy step, the
    paper's convention: its eigenvalue -0.3 is per control step)."""
    gim_reset_mode: str = "hold"
    """"hold" (as if the first observation had been held) or "zero" (empty history)."""


@dataclass
class RewardConfig:
    """Reward weights (each multiplied by the policy dt) and their parameters."""

    weights: dict[str, float] = field(
        default_factory=lambda: {
            "tracking_lin_vel": 1.0,
            "tracking_ang_vel": 0.5,
            "lin_vel_z": -2.0,
            "ang_vel_xy": -0.05,
            "orientation": -0.2,
            "dof_acc": -2.5e-7,
            "joint_power": -2e-5,
            "base_height": -1.0,
            "foot_clearance": -0.01,
            "action_rate": -0.01,
            "smoothness": -0.01,
            "collision": 0.0,
            "dof_pos_limits": -10.0,
        }
    )
    """Weight per term (kernels.rewards.REWARD_TERMS); 0 skips the term. HIMloco's terms and
    weights, plus dof_pos_limits (unitree_rl_gym's Go2 value; zero inside the soft limits).
    collision (unitree_rl_gym: -1) is available and off, as in HIMloco."""
    tracking_sigma: float = 0.25
    """Width of the exponential tracking kernels."""
    base_height_target: float = go2.NOMINAL_BASE_HEIGHT
    """Target base height above the terrain (the height scan's mean, legged_gym's and HIMloco's
    ground): the Go2 model's measured standing height under the PD law (0.265 m; Go1's 0.30 would
    ask for straight legs)."""
    clearance_target: float = -0.18
    """Target foot height in the base frame while swinging: 8 cm above the Go2's stance
    (-0.245 m), the same lift as HIMloco's -0.20 m on the taller Go1."""
    only_positive_rewards: bool = True
    """Clip each step's total reward at 0 (legged_gym's default). RECIPE gives HIMloco's False; with
    it the early per-step total was negative (action-rate, smoothness, lin_vel_z penalties at the
    initial action std 1) and the policy learned to fall at once: CPU, 64 envs, flat, gimloco, mean
    episode length 111 steps at iteration 4, 17 from iteration 39 on, with or without the collision
    penalty."""
    soft_dof_pos_limit: float = 0.9
    """Fraction of each joint's range inside which no limit penalty applies."""


@dataclass
class DomainRandConfig:
    """Randomisation of the robot and disturbances (paper Section V, HIMloco)."""

    friction: tuple[float, float] = (0.2, 1.25)
    """Per-env friction of the robot's geoms (sampled once at start-up, as legged_gym)."""
    payload: tuple[float, float] = (-1.0, 2.0)
    """Per-env mass added to the base, kg (start-up)."""
    com_offset: tuple[float, float] = (-0.05, 0.05)
    """Per-env offset of the base centre of mass, per axis, m (start-up)."""
    kp_factor: tuple[float, float] = (0.9, 1.1)
    """Per-env, per-joint factor on Kp (resampled at each reset). RECIPE gives only the range;
    HIMloco draws one factor per env, at each reset too. Per joint is the wider spread: a real
    Go2's twelve motors and their gains do not drift together."""
    kd_factor: tuple[float, float] = (0.9, 1.1)
    """Per-env, per-joint factor on Kd (reset)."""
    motor_strength: tuple[float, float] = (0.9, 1.1)
    """Per-env, per-joint factor on the PD torque (reset)."""
    max_delay_substeps: int = 3
    """Action delay drawn from U{0..max} physics substeps, per env at each reset and held over the
    episode (RECIPE gives only the range): a fixed latency per episode, as a given robot and
    control stack has, rather than a jitter redrawn every step."""
    push_interval_s: float = 16.0
    """Seconds between velocity pushes (per env, from its episode start); 0 disables pushes."""
    push_max_vel: float = 1.0
    """Pushes set the base xy velocity to U(-max, max) m/s per axis."""
    force_max: float = 30.0
    """Continuous disturbance force on the base, U(-max, max) N per axis of the base frame (held in
    that frame, like HIMloco's LOCAL_SPACE force, and observed by the critic there); 0 disables it.
    It acts on every substep until the next resample: the paper's "continuous forces of +/-30 N".
    HIMloco sets its force with Isaac Gym's apply_rigid_body_force_tensors on the resample step
    only; whether Isaac Gym holds it past that simulate call decides how much of it HIMloco's
    robots felt, and its code does not say, so the paper's words are followed."""
    force_interval_steps: int = 8
    """Policy steps between resamples of the disturbance force."""


@dataclass
class InitConfig:
    """How an episode starts."""

    joint_pos_scale: tuple[float, float] = (0.5, 1.5)
    """Initial joint angles = q0 x U(range) (legged_gym), clipped to the joint limits."""
    xy_range: float = 1.0
    """Base spawned at the tile origin + U(-range, range) m in x and y."""
    random_yaw: bool = True
    """Spawn with a random heading (legged_gym spawns facing +x; heading commands make any yaw
    equally likely later, so this only removes a start-of-episode bias)."""
    vel_range: float = 0.5
    """Initial base linear and angular velocities U(-range, range) per axis."""
    spawn_clearance: float = 0.02
    """Extra height above go2.SPAWN_HEIGHT + the terrain at the spawn point, and the least gap
    between each foot of the drawn pose and the terrain under it (the base is raised to keep it), m."""
    random_episode_start: bool = True
    """Draw the first episode's elapsed length from U{0..max}, so resets spread out over time."""


@dataclass
class TerminationConfig:
    """When an episode ends early."""

    base_contact: bool = True
    """Terminate when the base box touches the terrain."""
    max_tilt: float = 1.0
    """Terminate when the base tilts more than this (rad) from upright."""
    min_base_height: float = 0.1
    """Terminate when the base centre is lower than this above the terrain under it (m; the lower of
    the point under the base and the 187-point scan's mean, so that neither a riser under the base
    nor the treads ahead at the foot of a flight end an upright robot's episode): lying on the
    ground, or off the edge of the heightfield."""
    diverged_speed: float = 100.0
    """A generalised velocity entry above this (rad/s for the base's rotation and the joints, m/s
    for the base's translation) marks the env's state as diverged (exploding contacts), as NaN/inf
    does: it terminates, gets reward 0 and the standing estimator target for that step, and counts
    in Robustness/diverged_resets. The Go2's joints are limited to 30.1 / 30.1 / 15.7 rad/s
    (GO2.md); a trained policy's rollouts with exploration noise peak at 31 rad/s (99.9th
    percentile) and 130 rad/s at most (`python scripts/probe_outliers.py`, NOTES.md "Exploded envs
    in the estimator's loss"). The earlier bound, 1000, let exploded envs run on until a tilt or
    height termination and feed the estimator terminal velocities of up to 50 m/s."""
    diverged_lin_speed: float = 5.0
    """The same for the base's linear speed, m/s (the norm of its world velocity): past a Go2's
    top speed (~3.5-4 m/s) and twice the fastest command. Healthy rollouts of the probe above peak
    at 2.3 m/s (99.9th percentile); the exploded terminal states it found move at 5.2-50 m/s and
    made 92 % of the estimator's velocity MSE."""


@dataclass
class EnvConfig:
    """The Go2 locomotion environment."""

    num_envs: int = 4096
    """Number of parallel robots (MuJoCo Warp worlds)."""
    seed: int = 1
    """Seed of terrain layout (added to the grid's own), start-up randomisation and every per-step draw."""
    episode_length_s: float = 20.0
    """Episode time limit, seconds (1000 policy steps at 50 Hz)."""
    eval_mode: bool = False
    """Evaluation: no curriculum updates, no randomised episode starts; commands resampled every
    `eval_command_interval` steps from the given ranges, heading mode off."""
    eval_command_interval: int = 25
    """Policy steps between command resamples in evaluation mode (paper: 25 = 0.5 s)."""
    sim: SimConfig = field(default_factory=SimConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    observations: ObservationConfig = field(default_factory=ObservationConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    domain_rand: DomainRandConfig = field(default_factory=DomainRandConfig)
    init: InitConfig = field(default_factory=InitConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)


def _fail(name: str, value, allowed: str) -> ValueError:
    return ValueError(f"EnvConfig.{name} = {value!r} is invalid: allowed {allowed}")


def _check_range(name: str, value: tuple[float, float], low_bound: float | None = None) -> None:
    if len(value) != 2 or not all(math.isfinite(v) for v in value) or value[0] > value[1]:
        raise _fail(name, value, "a (low, high) pair of finite numbers with low <= high")
    if low_bound is not None and value[0] < low_bound:
        raise _fail(name, value, f"a (low, high) pair with low >= {low_bound}")


def is_int(value) -> bool:
    """An int that is not a bool (the checks of EnvConfig and TrainConfig)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number_in(value, low: float, high: float = math.inf, open_low=False, open_high=False) -> bool:
    """`value` a finite number (not a bool) in [low, high]; open_low / open_high exclude the end."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok:
        return False
    return (value > low if open_low else value >= low) and (value < high if open_high else value <= high)


def _check_number(
    name: str, value, allowed: str, low: float, high: float = math.inf, open_low=False, open_high=False
) -> None:
    """`value` a finite number in [low, high] (open_low / open_high exclude the end), else _fail."""
    if not is_number_in(value, low, high, open_low, open_high):
        raise _fail(name, value, allowed)


@functools.cache
def mjcf_facts() -> tuple[float, float]:
    """(physics timestep s, nominal base mass kg) of go2.GO2_XML, read from the MJCF text (no
    compile), so `validate` can check step counts and payloads before any model is built."""
    root = ET.parse(go2.GO2_XML).getroot()
    option = root.find("option")
    timestep = float(option.get("timestep", "0.002")) if option is not None else 0.002  # MuJoCo's default
    base = next(b for b in root.iter("body") if b.get("name") == go2.BASE_BODY)
    return timestep, float(base.find("inertial").get("mass"))


def validate(cfg: EnvConfig) -> None:
    """Raise ValueError naming the first invalid field and its allowed values."""
    from kernels.gim import MAX_WINDOW
    from kernels.rewards import REWARD_TERMS
    from terrains.grid import validate as validate_grid

    if cfg.num_envs < 1:
        raise _fail("num_envs", cfg.num_envs, "an integer >= 1")
    if not cfg.episode_length_s > 0:
        raise _fail("episode_length_s", cfg.episode_length_s, "a positive number of seconds")
    if cfg.eval_command_interval < 1:
        raise _fail("eval_command_interval", cfg.eval_command_interval, "an integer >= 1")
    if cfg.sim.decimation < 1:
        raise _fail("sim.decimation", cfg.sim.decimation, "an integer >= 1")
    timestep, base_mass = mjcf_facts()
    dt = cfg.sim.decimation * timestep
    # Go2Env.max_episode_length = round(episode_length_s / dt): at least one policy step.
    if not (math.isfinite(cfg.episode_length_s) and round(cfg.episode_length_s / dt) >= 1):
        raise _fail(
            "episode_length_s",
            cfg.episode_length_s,
            f"a finite length that rounds to >= 1 policy step of sim.decimation x timestep = "
            f"{cfg.sim.decimation} x {timestep:g} s: more than {dt / 2:g} s",
        )
    w = cfg.sim.compile_workers
    if w is not None and not (is_int(w) and w >= 1):
        raise _fail("sim.compile_workers", w, "None (one per core) or an integer >= 1")
    if cfg.sim.nconmax < 4:
        raise _fail("sim.nconmax", cfg.sim.nconmax, "an integer >= 4 (one contact per foot)")
    if cfg.sim.njmax < 16:
        raise _fail("sim.njmax", cfg.sim.njmax, "an integer >= 16 (4 pyramidal foot contacts)")
    if cfg.terrain.kind not in TERRAIN_KINDS:
        raise _fail("terrain.kind", cfg.terrain.kind, " or ".join(repr(k) for k in TERRAIN_KINDS))
    for name in cfg.terrain.grid.proportions:
        if name not in TYPE_NAMES:
            raise _fail("terrain.grid.proportions", name, f"tile types {TYPE_NAMES}")
    validate_grid(cfg.terrain.grid)
    if cfg.terrain.max_init_level < 0:
        raise _fail("terrain.max_init_level", cfg.terrain.max_init_level, "an integer >= 0")
    rows = cfg.terrain.grid.rows if cfg.terrain.kind == "grid" else 1
    level = cfg.terrain.fixed_level
    if level is not None and not (type(level) is int and 0 <= level < rows):
        raise _fail("terrain.fixed_level", level, f"None or a row in [0, {rows - 1}]")
    _check_number(
        "terrain.friction", cfg.terrain.friction, "a positive finite friction coefficient", 0.0, open_low=True
    )
    if cfg.control.action_scale <= 0:
        raise _fail("control.action_scale", cfg.control.action_scale, "a positive number")
    if cfg.control.kp < 0 or cfg.control.kd < 0:
        raise _fail("control.kp/kd", (cfg.control.kp, cfg.control.kd), "non-negative gains")
    if cfg.control.clip_actions <= 0:
        raise _fail("control.clip_actions", cfg.control.clip_actions, "a positive number")
    c = cfg.commands
    for name in ("lin_vel_x", "lin_vel_y", "ang_vel_z"):
        _check_range(f"commands.{name}", getattr(c, name))
    if c.resampling_time_s <= 0:
        raise _fail("commands.resampling_time_s", c.resampling_time_s, "a positive number of seconds")
    if c.max_lin_vel_x < max(abs(c.lin_vel_x[0]), abs(c.lin_vel_x[1])):
        raise _fail("commands.max_lin_vel_x", c.max_lin_vel_x, ">= the base lin_vel_x range")
    if not 0.0 <= c.wide_fraction <= 1.0:
        raise _fail("commands.wide_fraction", c.wide_fraction, "a fraction in [0, 1]")
    _check_number("commands.heading_stiffness", c.heading_stiffness, "a finite gain >= 0 (1/s)", 0.0)
    _check_number("commands.wz_limit", c.wz_limit, "a finite yaw rate >= 0 (rad/s)", 0.0)
    _check_number(
        "commands.curriculum_step", c.curriculum_step, "a finite widening > 0 (m/s)", 0.0, open_low=True
    )
    # The score is the mean tracking reward over its maximum, at most 1, and must exceed the
    # threshold: at 1 or more the range never widens (commands.curriculum=false says that).
    threshold_allowed = "a fraction in [0, 1) (the tracking score, at most 1, must exceed it)"
    _check_number(
        "commands.curriculum_threshold", c.curriculum_threshold, threshold_allowed, 0.0, 1.0, open_high=True
    )
    if not (is_int(c.curriculum_min_iterations) and c.curriculum_min_iterations >= 0):
        raise _fail("commands.curriculum_min_iterations", c.curriculum_min_iterations, "an integer >= 0")
    o = cfg.observations
    for name in (
        "lin_vel_scale",
        "ang_vel_scale",
        "dof_pos_scale",
        "dof_vel_scale",
        "height_scale",
        "force_scale",
        "noise_level",
        "noise_ang_vel",
        "noise_gravity",
        "noise_dof_pos",
        "noise_dof_vel",
    ):
        if getattr(o, name) < 0:
            raise _fail(f"observations.{name}", getattr(o, name), "a non-negative number")
    # A clip of 0 zeroes every observation.
    _check_number(
        "observations.clip",
        o.clip,
        "a positive number (observations are clipped to +/- it)",
        0.0,
        open_low=True,
    )
    if o.history_length < 1:
        raise _fail("observations.history_length", o.history_length, "an integer >= 1")
    if o.gim_dim < 1:
        raise _fail("observations.gim_dim", o.gim_dim, "an integer >= 1")
    if not o.gim_eigenvalue < 0:
        raise _fail("observations.gim_eigenvalue", o.gim_eigenvalue, "a negative number")
    if o.gim_window is not None and not (is_int(o.gim_window) and 1 <= o.gim_window <= MAX_WINDOW):
        raise _fail(
            "observations.gim_window",
            o.gim_window,
            f"None (infinite window) or an integer in [1, {MAX_WINDOW}] (kernels.gim.MAX_WINDOW)",
        )
    _check_number("observations.gim_dt", o.gim_dt, "a positive finite number", 0.0, open_low=True)
    if o.gim_reset_mode not in ("hold", "zero"):
        raise _fail("observations.gim_reset_mode", o.gim_reset_mode, "'hold' or 'zero'")
    for name in cfg.rewards.weights:
        if name not in REWARD_TERMS:
            raise _fail("rewards.weights", name, f"reward terms {REWARD_TERMS}")
    if cfg.rewards.tracking_sigma <= 0:
        raise _fail("rewards.tracking_sigma", cfg.rewards.tracking_sigma, "a positive number")
    if not 0 < cfg.rewards.soft_dof_pos_limit <= 1:
        raise _fail("rewards.soft_dof_pos_limit", cfg.rewards.soft_dof_pos_limit, "a fraction in (0, 1]")
    r = cfg.domain_rand
    _check_range("domain_rand.friction", r.friction, 0.0)
    _check_range("domain_rand.payload", r.payload)
    if not base_mass + r.payload[0] > 0:
        raise _fail(
            "domain_rand.payload",
            r.payload,
            f"a (low, high) pair with low > -{base_mass:g} kg, the nominal base mass (a positive mass)",
        )
    _check_range("domain_rand.com_offset", r.com_offset)
    for name in ("kp_factor", "kd_factor", "motor_strength"):
        _check_range(f"domain_rand.{name}", getattr(r, name), 0.0)
    if r.max_delay_substeps < 0 or r.max_delay_substeps > cfg.sim.decimation:
        raise _fail(
            "domain_rand.max_delay_substeps",
            r.max_delay_substeps,
            f"an integer in [0, sim.decimation={cfg.sim.decimation}]",
        )
    for name in ("push_interval_s", "push_max_vel", "force_max"):
        if getattr(r, name) < 0:
            raise _fail(f"domain_rand.{name}", getattr(r, name), "a non-negative number")
    if r.force_interval_steps < 1:
        raise _fail("domain_rand.force_interval_steps", r.force_interval_steps, "an integer >= 1")
    _check_range("init.joint_pos_scale", cfg.init.joint_pos_scale, 0.0)
    for name in ("xy_range", "vel_range", "spawn_clearance"):
        if getattr(cfg.init, name) < 0:
            raise _fail(f"init.{name}", getattr(cfg.init, name), "a non-negative number")
    if not 0 < cfg.termination.max_tilt <= math.pi:
        raise _fail("termination.max_tilt", cfg.termination.max_tilt, "an angle in (0, pi] rad")
    for name in ("diverged_speed", "diverged_lin_speed"):
        value = getattr(cfg.termination, name)
        if not (math.isfinite(value) and value > 0):
            raise _fail(f"termination.{name}", value, "a positive finite speed")


def replace(cfg, **changes):
    """dataclasses.replace for nested configs: replace(cfg, **{"sim.decimation": 2})."""
    top: dict = {}
    nested: dict[str, dict] = {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            top[head] = value
    for head, sub in nested.items():
        top[head] = replace(getattr(cfg, head), **sub)
    return dataclasses.replace(cfg, **top)
