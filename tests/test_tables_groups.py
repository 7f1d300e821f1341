"""gimwarp.tables keeps runs of one variant apart when their settings differ (an A/B is two columns,
not two seeds), and together when only the seed, the run length or the save date differ."""

import pytest


def _run(root, name: str, seed: int, level: float, **config) -> str:
    import yaml
    from torch.utils.tensorboard import SummaryWriter

    run = root / name
    run.mkdir(parents=True)
    cfg = {"variant": config.pop("variant", "gimloco"), "env": {"seed": seed, "num_envs": 8}, **config}
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    writer = SummaryWriter(log_dir=str(run))
    for it in range(10):
        writer.add_scalar("Curriculum/terrain_level", level, it)
    writer.close()
    return str(run)


def _labels(*runs: str) -> list[str]:
    """The group name gimwarp.tables gives each run (its variant, with the settings that differ)."""
    from gimwarp import tables

    return [r.variant for r in tables.group_by_settings([tables.load_run(p) for p in runs])]


def test_an_ab_of_one_variant_is_two_groups(tmp_path):
    from gimwarp import tables

    runs = [
        _run(tmp_path, "tied_s1", 1, 4.0, estimator={"learning_rate_scale": 1.0}),
        _run(tmp_path, "tied_s2", 2, 5.0, estimator={"learning_rate_scale": 1.0}, max_iterations=7),
        _run(tmp_path, "slow_s1", 1, 6.0, estimator={"learning_rate_scale": 0.01}),
        _run(tmp_path, "him_s1", 1, 3.0, variant="himloco"),
    ]
    summary = tables.main(tables.TablesArgs(runs=runs, out_dir=str(tmp_path / "out")))
    v = summary["variants"]
    tied, slow = "gimloco [estimator.learning_rate_scale=1.0]", "gimloco [estimator.learning_rate_scale=0.01]"
    assert set(v) == {tied, slow, "himloco"}
    assert v[tied]["seeds"] == [1, 2] and v[tied]["MRTL_mean"] == pytest.approx(4.5)
    assert v[slow]["seeds"] == [1] and v[slow]["MRTL_mean"] == pytest.approx(6.0)


def test_a_config_saved_before_a_field_existed_groups_with_what_it_trained_as(tmp_path):
    """No estimator.learning_rate_scale in the older config: it trained at the tied rate (1), so it
    is a seed of the run that says 1 (not of today's default, 0.01), and fields added since at their
    old behaviour (estimator.learning_rate None) do not split it off either."""
    from gimwarp import tables

    old = _run(tmp_path, "old", 1, 4.0)
    new = _run(tmp_path, "new", 2, 5.0, estimator={"learning_rate_scale": 1.0, "learning_rate": None})
    summary = tables.main(tables.TablesArgs(runs=[old, new], out_dir=str(tmp_path / "a")))
    assert list(summary["variants"]) == ["gimloco"]
    assert summary["variants"]["gimloco"]["seeds"] == [1, 2]

    newer = _run(tmp_path, "newer", 3, 6.0, estimator={"learning_rate_scale": 0.01})
    summary = tables.main(tables.TablesArgs(runs=[old, newer], out_dir=str(tmp_path / "b")))
    assert sorted(summary["variants"]) == [
        "gimloco [estimator.learning_rate_scale=0.01]",
        "gimloco [estimator.learning_rate_scale=1.0]",
    ]


def test_a_long_difference_is_counted_not_listed(tmp_path):

    a = _run(tmp_path, "a", 1, 1.0, num_steps_per_env=24, tf32_matmul=True, estimator={"temperature": 3.0})
    b = _run(tmp_path, "b", 1, 2.0, num_steps_per_env=100, tf32_matmul=False, estimator={"temperature": 1.0})
    c = _run(tmp_path, "c", 1, 3.0, num_steps_per_env=50, tf32_matmul=False, estimator={"temperature": 2.0})
    names = _labels(a, b, c)
    assert len(set(names)) == 3
    assert names[0] == "gimloco [estimator.temperature=3.0, num_steps_per_env=24, tf32_matmul=True]"
    # a fourth differing key is counted
    d = _run(
        tmp_path,
        "d",
        1,
        4.0,
        num_steps_per_env=24,
        tf32_matmul=True,
        estimator={"temperature": 3.0},
        save_interval=5,
        ppo={"gamma": 0.9},
    )
    names = _labels(a, d)
    assert names[1] == "gimloco [ppo.gamma=0.9]"  # save_interval is not a setting
    named_alike = {"num_steps_per_env": 100, "estimator": {"temperature": 1.0}, "ppo": {"gamma": 0.9}}
    e = _run(tmp_path, "e", 1, 4.0, tf32_matmul=False, **named_alike)
    names = _labels(a, e)
    assert names[1].startswith(
        "gimloco [estimator.temperature=1.0, num_steps_per_env=100, ppo.gamma=0.9, +1 more #"
    )
    # two settings that agree on the three named keys and differ in a fourth keep apart
    f = _run(tmp_path, "f", 1, 4.0, tf32_matmul=True, **named_alike)
    names = _labels(a, e, f)
    assert len(set(names)) == 3, names
