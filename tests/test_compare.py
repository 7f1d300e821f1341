"""gimwarp.compare: runs side by side at the same iterations, from their TensorBoard logs."""

import math

import pytest


def _write_run(root, name: str, iterations: int, level_per_iteration: float, lr: float) -> str:
    from torch.utils.tensorboard import SummaryWriter

    run = root / name
    run.mkdir(parents=True)
    writer = SummaryWriter(log_dir=str(run))
    for it in range(iterations):
        writer.add_scalar("Curriculum/terrain_level", level_per_iteration * it, it)
        # alternating by a factor 4: geometric mean 2 * lr, arithmetic mean 2.5 * lr
        writer.add_scalar("Loss/learning_rate", lr * (4.0 if it % 2 else 1.0), it)
        writer.add_scalar("Perf/collection_time", 3.0, it)
        writer.add_scalar("Perf/learning_time", 3.0, it)
    writer.close()
    return str(run)


def test_rows_are_window_means_at_each_iteration(tmp_path):
    from gimwarp import compare

    a = _write_run(tmp_path, "a", 20, 0.1, 1e-4)
    b = _write_run(tmp_path, "b", 10, 0.2, 1e-3)
    table = compare.main(compare.CompareArgs(runs=[a, b], iterations=[3, 9, 15], window=4))
    # level: mean of iterations it-3..it of slope * iteration = slope * (it - 1.5)
    assert table["Curriculum/terrain_level"][0] == pytest.approx([0.1 * 1.5, 0.2 * 1.5])
    assert table["Curriculum/terrain_level"][1] == pytest.approx([0.1 * 7.5, 0.2 * 7.5])
    # run b stops at iteration 9: no value at 15
    assert table["Curriculum/terrain_level"][2][0] == pytest.approx(0.1 * 13.5)
    assert math.isnan(table["Curriculum/terrain_level"][2][1])
    # the learning rate's geometric mean over an even window of 1x and 4x
    assert table["Loss/learning_rate"][1] == pytest.approx([2e-4, 2e-3])
    # minutes: 6 s per iteration, iterations 0..it
    assert table["minutes"][0] == pytest.approx([0.4, 0.4])
    assert table["minutes"][1] == pytest.approx([1.0, 1.0])
    assert math.isnan(table["minutes"][2][1])
    # a tag neither run logged
    assert all(math.isnan(v) for v in table["Metrics/NLTS"][0])


def test_a_tag_missing_its_last_iterations_still_has_a_value_there(tmp_path, capsys):
    """NLTS logged on iterations 0-5 only, the run going on to 9: the row at 8 is the window's mean
    of what was logged, not "-"; two runs of one folder name are told apart by their parents."""
    from torch.utils.tensorboard import SummaryWriter

    from gimwarp import compare

    run = tmp_path / "x" / "same"
    writer = SummaryWriter(log_dir=str(run))
    for it in range(10):
        writer.add_scalar("Curriculum/terrain_level", 1.0, it)
        if it <= 5:
            writer.add_scalar("Metrics/NLTS", 0.1 * it, it)
    writer.close()
    other = _write_run(tmp_path / "y", "same", 10, 0.1, 1e-4)
    table = compare.main(compare.CompareArgs(runs=[str(run), other], iterations=[8], window=2))
    assert table["Metrics/NLTS"][0][0] == pytest.approx(0.45)  # iterations 4 and 5
    assert "| iteration | x/same | y/same |" in capsys.readouterr().out


def test_the_window_is_shorter_at_the_start_and_the_text_has_every_run(tmp_path, capsys):
    from gimwarp import compare

    a = _write_run(tmp_path, "first_run", 5, 1.0, 1e-4)
    table = compare.main(compare.CompareArgs(runs=[a], iterations=[1], window=50))
    assert table["Curriculum/terrain_level"][0] == [pytest.approx(0.5)]  # iterations 0 and 1
    out = capsys.readouterr().out
    assert "| iteration | first_run |" in out and "| 1 | 0.500 |" in out


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("window", 0, "--window"), ("iterations", [], "--iterations"), ("iterations", [-1], "--iterations")],
)
def test_bad_arguments_are_refused_by_name(tmp_path, field, value, message):
    from gimwarp import compare

    a = _write_run(tmp_path, "a", 3, 1.0, 1e-4)
    args = compare.CompareArgs(runs=[a], **{field: value})
    with pytest.raises(ValueError, match=message):
        compare.main(args)
