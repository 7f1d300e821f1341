"""gimwarp.tables finds where a run resumed from a checkpoint (its per-part run_info records) and
marks those iterations in Fig. 4."""

import json

from gimwarp import tables


def _records(folder, *names: str) -> None:
    for n in names:
        (folder / n).write_text(json.dumps({"card": "cpu"}))


def test_each_earlier_part_record_starts_a_resume_at_the_next_iteration(tmp_path):
    # as scripts/collect_chunk.sh leaves a run of four device chunks (a record for the last one too),
    # with a retried resume from 2809 (train.py's _2) and files that are no record
    _records(tmp_path, "run_info_to_954.json", "run_info_to_2809.json", "run_info_to_2809_2.json")
    _records(tmp_path, "run_info_to_3449.json", "run_info_to_4303.json")
    _records(tmp_path, "run_info.json", "run_info_to_x.json")
    assert tables.resume_iterations(str(tmp_path), last_iteration=4303) == [955, 2810, 3450]


def test_a_run_resumed_in_its_own_folder(tmp_path):
    # train.py: the earlier part's record renamed beside the running part's run_info.json
    _records(tmp_path, "run_info_to_99.json", "run_info.json")
    assert tables.resume_iterations(str(tmp_path), last_iteration=150) == [100]
    assert tables.resume_iterations(str(tmp_path / ".."), last_iteration=150) == []


def test_the_curves_mark_the_resumes_of_each_variant(tmp_path, monkeypatch):
    from matplotlib.figure import Figure
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "gimloco_s1"
    run.mkdir()
    (run / "config.yaml").write_text("variant: gimloco\nenv: {seed: 1, num_envs: 8}\n")
    writer = SummaryWriter(log_dir=str(run))
    for it in range(20):
        writer.add_scalar("Metrics/NLTS", 0.5, it)
    writer.close()
    _records(run, "run_info_to_9.json", "run_info_to_19.json")
    loaded = tables.load_run(str(run))
    assert loaded.resumes == [10]

    saved, save = [], Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: (saved.append(fig), save(fig, *a, **k)))
    tables.plot_curves([loaded], str(tmp_path / "fig4.png"))
    ax = saved[0].axes[0]  # NLTS
    vertical = [line for line in ax.lines if line.get_linestyle() == ":" and len(line.get_xdata()) == 2]
    assert [tuple(line.get_xdata()) for line in vertical] == [(10, 10)]
    assert "resumed from a checkpoint" in [t.get_text() for t in ax.get_legend().get_texts()]
