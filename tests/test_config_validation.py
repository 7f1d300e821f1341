"""Config validation: every bad value of EnvConfig and TrainConfig fails with a ValueError naming its
dotted field and what is allowed, before any env is built; "null" overrides of optional fields."""

import math
import re

import pytest

import train
from gimwarp.config import EnvConfig, mjcf_facts, replace, validate
from gimwarp.config_io import apply_overrides
from gimwarp.train_config import ACTIVATIONS, TrainConfig, apply_variant, validate_train
from kernels.gim import MAX_WINDOW


def test_mjcf_facts_match_the_compiled_model():
    import mujoco

    from assets import go2

    mjm = mujoco.MjModel.from_xml_path(str(go2.GO2_XML))
    timestep, base_mass = mjcf_facts()
    assert timestep == pytest.approx(mjm.opt.timestep)
    assert base_mass == pytest.approx(mjm.body_mass[mjm.body(go2.BASE_BODY).id])


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("domain_rand.payload", (-10.0, 2.0), "low > -6.921 kg"),
        ("domain_rand.payload", (-6.921, 2.0), "nominal base mass"),
        ("observations.clip", 0.0, "a positive number"),
        ("observations.clip", -1.0, "a positive number"),
        ("commands.wz_limit", -1.0, ">= 0"),
        ("commands.heading_stiffness", -0.5, ">= 0"),
        ("commands.heading_stiffness", math.nan, "finite"),
        ("commands.curriculum_step", 0.0, "> 0"),
        ("commands.curriculum_threshold", 1.0, r"\[0, 1\)"),
        ("commands.curriculum_threshold", -0.1, r"\[0, 1\)"),
        ("commands.curriculum_min_iterations", -1, ">= 0"),
        ("commands.curriculum_min_iterations", 2.5, "an integer"),
        ("terrain.friction", 0.0, "positive"),
        ("terrain.fixed_level", 10, r"None or a row in \[0, 9\]"),
        ("terrain.fixed_level", -1, r"\[0, 9\]"),
        ("terrain.fixed_level", 1.0, r"\[0, 9\]"),
        ("terrain.friction", math.inf, "finite"),
        ("episode_length_s", 0.01, r"more than 0\.01 s"),  # 0.5 policy steps rounds to 0
        ("episode_length_s", math.inf, "finite"),
        ("sim.compile_workers", "2", "None .* or an integer >= 1"),
        ("sim.compile_workers", 2.5, "None .* or an integer >= 1"),
        ("sim.compile_workers", True, "None .* or an integer >= 1"),
        ("observations.gim_window", MAX_WINDOW + 1, rf"\[1, {MAX_WINDOW}\]"),
        ("observations.gim_window", 6.0, "an integer"),
        ("observations.gim_dt", 0.0, "positive"),
        ("observations.gim_dt", float("nan"), "positive"),
    ],
)
def test_bad_env_values_name_their_field(field, value, allowed):
    with pytest.raises(ValueError, match=rf"EnvConfig\.{re.escape(field)} = .* allowed .*{allowed}"):
        validate(replace(EnvConfig(), **{field: value}))


@pytest.mark.parametrize(
    "changes",
    [
        {"domain_rand.payload": (-6.9, 2.0)},
        {"observations.gim_window": None},
        {"observations.gim_window": MAX_WINDOW},
        {"episode_length_s": 0.011},  # 0.55 policy steps: one
        {"sim.decimation": 1, "episode_length_s": 0.003, "domain_rand.max_delay_substeps": 1},
        {"commands.curriculum_threshold": 0.0, "commands.curriculum_min_iterations": 0},
        {"commands.heading_stiffness": 0.0, "commands.wz_limit": 0.0},
        {"sim.compile_workers": 1},
    ],
)
def test_edge_values_are_accepted(changes):
    validate(replace(EnvConfig(), **changes))


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("ppo.schedule", "cosine", "'adaptive' or 'fixed'"),
        ("ppo.learning_rate", 0.0, "> 0"),
        ("ppo.learning_rate", math.nan, "> 0"),
        ("ppo.clip_param", -0.2, "> 0"),
        ("ppo.gamma", 0.0, r"\(0, 1\]"),
        ("ppo.gamma", 1.01, r"\(0, 1\]"),
        ("ppo.lam", -0.1, r"\[0, 1\]"),
        ("ppo.lam", 1.5, r"\[0, 1\]"),
        ("ppo.num_learning_epochs", 0, ">= 1"),
        ("ppo.num_mini_batches", 0, ">= 1"),
        ("ppo.num_mini_batches", 4096 * 24 + 1, "at most env.num_envs x num_steps_per_env"),
        ("ppo.max_grad_norm", 0.0, "> 0"),
        ("ppo.desired_kl", 0.0, "> 0"),
        ("ppo.entropy_coef", -0.01, ">= 0"),
        ("ppo.value_loss_coef", -1.0, ">= 0"),
        ("policy.init_std", 0.0, "> 0"),
        ("policy.actor_hidden_dims", (512, 0, 128), "integer >= 1"),
        ("policy.critic_hidden_dims", (), "non-empty"),
        ("policy.one_step_branch_dims", (), "non-empty"),
        ("policy.gim_branch_dims", (256, 12.5), "integer >= 1"),
        ("policy.activation", "leaky", "'elu'"),
        ("estimator.latent_dim", 0, ">= 1"),
        ("estimator.num_prototypes", 0, ">= 1"),
        ("estimator.hidden_dims", (128, -1), "integer >= 1"),
        ("estimator.temperature", 0.0, "> 0"),
        ("estimator.sinkhorn_eps", -0.05, "> 0"),
        ("estimator.sinkhorn_iters", 0, ">= 1"),
        ("estimator.max_grad_norm", 0.0, "> 0"),
        ("estimator.learning_rate", 0.0, r"None or a number in \(0, 1\]"),
        ("estimator.learning_rate", float("nan"), r"None or a number in \(0, 1\]"),
        ("estimator.learning_rate_scale", 0.0, r"a number in \(0, 1\]"),
        ("estimator.learning_rate_scale", 2.0, r"a number in \(0, 1\]"),
        ("num_steps_per_env", 0, ">= 1"),
        ("max_iterations", -1, ">= 0"),
        ("save_interval", 0, ">= 1"),
        ("variant", "gim", "gimloco"),
        ("logger", "wandbb", "'tensorboard', 'wandb' or 'neptune'"),
    ],
)
def test_bad_train_values_name_their_field(field, value, allowed):
    cfg = replace(TrainConfig(), **{field: value})
    pattern = rf"TrainConfig\.{re.escape(field)} = .* allowed .*{allowed}"
    with pytest.raises(ValueError, match=pattern):
        validate_train(cfg)
    with pytest.raises(ValueError, match=pattern):
        apply_variant(cfg)


def test_an_uploading_writer_is_checked_before_any_work(monkeypatch):
    """rsl-rl builds its writer after the env: a missing package or Neptune's unset credentials
    would end the run once the simulator is up. train.py checks them first; the config's own check
    (which also runs where a W&B run's checkpoint is only read) needs neither."""
    import importlib.util

    from rsl_rl.utils import NeptuneLogWriter, WandbLogWriter
    from rsl_rl.utils.utils import resolve_class

    from gimwarp.train_config import check_logger_can_run, rsl_rl_config

    installed = {"wandb": False, "neptune": False}
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: object() if installed.get(name) else find_spec(name, *a)
    )
    monkeypatch.delenv("NEPTUNE_API_TOKEN", raising=False)
    monkeypatch.setenv("NEPTUNE_USERNAME", "someone")
    for name in ("wandb", "neptune"):
        cfg = replace(TrainConfig(), logger=name)
        validate_train(cfg)
        with pytest.raises(
            ValueError, match=rf"TrainConfig\.logger = '{name}' .* not installed: pip install {name}"
        ):
            check_logger_can_run(cfg)
        with pytest.raises(ValueError, match=rf"TrainConfig\.logger = '{name}' .* not installed"):
            train.main(train.TrainArgs(device="cpu", num_envs=8, overrides=(f"logger={name}",), export=False))
        installed[name] = True
    check_logger_can_run(replace(TrainConfig(), logger="wandb"))
    with pytest.raises(ValueError, match=r"TrainConfig\.logger = 'neptune' .*NEPTUNE_API_TOKEN not set"):
        check_logger_can_run(replace(TrainConfig(), logger="neptune"))
    monkeypatch.setenv("NEPTUNE_API_TOKEN", "token")
    check_logger_can_run(replace(TrainConfig(), logger="neptune"))
    with pytest.raises(ValueError, match=r"TrainConfig\.log_project = ''"):
        validate_train(replace(TrainConfig(), logger="wandb", log_project=""))
    # rsl-rl gets the class form with the project (its plain strings are deprecated and leave the
    # project unset), and resolves it to its own writers
    for name, writer in (("wandb", WandbLogWriter), ("neptune", NeptuneLogWriter)):
        logger_cfg = rsl_rl_config(replace(TrainConfig(), logger=name, log_project="go2"))["logger"]
        assert resolve_class(logger_cfg) == (writer, {"project_name": "go2"})
    assert rsl_rl_config(TrainConfig())["logger"] == "tensorboard"


def test_train_validation_covers_the_env():
    with pytest.raises(ValueError, match=r"EnvConfig\.observations\.clip"):
        validate_train(replace(TrainConfig(), **{"env.observations.clip": 0.0}))


def test_every_activation_resolves_in_rsl_rl():
    from rsl_rl.utils import resolve_nn_activation

    for name in ACTIVATIONS:
        resolve_nn_activation(name)
    validate_train(replace(TrainConfig(), **{"policy.activation": "ReLU"}))  # rsl-rl lower-cases


def test_null_overrides_an_optional_field_only():
    cfg = apply_overrides(TrainConfig(), ["env.observations.gim_window=null", "env.sim.compile_workers=2"])
    assert cfg.env.observations.gim_window is None and cfg.env.sim.compile_workers == 2
    back = apply_overrides(cfg, ["env.observations.gim_window=8", "env.sim.compile_workers=null"])
    assert back.env.observations.gim_window == 8 and back.env.sim.compile_workers is None
    for item in ("env.sim.njmax=null", "env.rewards.weights.collision=null", "ppo.gamma=null"):
        with pytest.raises(ValueError, match=rf"{re.escape(item)}.*got None \(null only for"):
            apply_overrides(TrainConfig(), [item])


def test_overrides_read_exponent_floats():
    """PyYAML reads "1e-5" (no dot) as a string; an override means the number."""
    cfg = apply_overrides(TrainConfig(), ["ppo.learning_rate=5e-4", "estimator.learning_rate=1E-6"])
    assert cfg.ppo.learning_rate == 5e-4 and cfg.estimator.learning_rate == 1e-6
    assert apply_overrides(TrainConfig(), ["ppo.learning_rate=.5e-3"]).ppo.learning_rate == 5e-4
    assert apply_overrides(TrainConfig(), ["log_project=1e5x"]).log_project == "1e5x"  # not a number


def test_overrides_are_validated():
    with pytest.raises(ValueError, match=r"TrainConfig\.ppo\.gamma = 2"):
        apply_overrides(TrainConfig(), ["ppo.gamma=2"])
    with pytest.raises(ValueError, match=r"EnvConfig\.observations\.gim_window = 40000"):
        apply_overrides(TrainConfig(), ["env.observations.gim_window=40000"])


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("ppo.schedule=cosine", "ppo.schedule"),
        ("ppo.gamma=1.5", "ppo.gamma"),
        ("policy.activation=leaky", "policy.activation"),
        ("estimator.sinkhorn_iters=0", "estimator.sinkhorn_iters"),
        ("env.domain_rand.payload=[-10,2]", "domain_rand.payload"),
        ("env.commands.wz_limit=-1", "commands.wz_limit"),
        ("env.episode_length_s=0.001", "episode_length_s"),
        ('env.sim.compile_workers="2"', "sim.compile_workers"),
        ("env.terrain.grid.types.stairs.tread=0", "types.stairs.tread"),
    ],
)
def test_train_cli_rejects_bad_overrides_before_any_work(override, field):
    """train.build_config (the CLI's config, before the device and the env) names the field."""
    args = train.TrainArgs(device="cpu", overrides=(override,))
    with pytest.raises(ValueError, match=re.escape(field)):
        train.build_config(args, on_gpu=False)


def test_train_cli_accepts_a_null_gim_window():
    args = train.TrainArgs(device="cpu", overrides=("env.observations.gim_window=null",))
    assert train.build_config(args, on_gpu=False).env.observations.gim_window is None


def test_the_small_cpu_run_gives_every_terrain_type_a_column():
    """Without a GPU and --num-envs, train.py shrinks the grid; every type of the published grid
    keeps a column (the published shares would drop the two 5 % slopes at 5 or 6 columns)."""
    import warnings

    from terrains.grid import column_types

    cfg = train.build_config(train.TrainArgs(device="cpu"), on_gpu=False)
    published = TrainConfig().env.terrain.grid
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        columns = column_types(cfg.env.terrain.grid)
    assert sorted(columns) == sorted(t for t, share in published.proportions.items() if share > 0)
    assert (cfg.env.num_envs, cfg.max_iterations, cfg.env.terrain.grid.rows) == (32, 6, 4)


def test_a_run_saved_before_the_estimator_scale_existed_resumes_at_the_tied_rate():
    """The estimator's rate was PPO's (scale 1) until the scale was added; the default is 0.01 now.
    A config saved without the field resumes as it trained, one saved with it keeps its value, and
    the saved dict is not modified."""
    from gimwarp.config_io import to_dict
    from gimwarp.train_config import TrainConfig, saved_train_config

    assert TrainConfig().estimator.learning_rate_scale == 0.01
    old = to_dict(TrainConfig())
    del old["estimator"]["learning_rate_scale"]
    assert saved_train_config(old).estimator.learning_rate_scale == 1.0
    assert "learning_rate_scale" not in old["estimator"]
    kept = to_dict(TrainConfig())
    kept["estimator"]["learning_rate_scale"] = 0.1
    assert saved_train_config(kept).estimator.learning_rate_scale == 0.1
    assert saved_train_config(to_dict(TrainConfig())) == TrainConfig()
