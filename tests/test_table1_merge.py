"""Table I reports evaluated apart, put side by side (gimwarp.table1.merge_reports and its CLI)."""

import csv
import json

import pytest

from gimwarp import table1


def _report(labels, card="CPU", commit="a" * 40, steps=500, seed=1, base=1.0):
    """A gimwarp.evaluate report with every cell of two terrains and two ranges; cell values are
    `base` + a per-cell offset, so that each column's numbers are its own."""
    settings = {
        "card": card,
        "commit": commit,
        "date": "2026-12-24T06:00:00",
        "num_envs": 8,
        "trials": 8,
        "repeats": 1,
        "steps": steps,
        "command_interval": 25,
        "difficulty": 0.5,
        "seed": seed,
        "grid_seeds": [seed],
        "spawn_range": 3.5,
        "cols": 4,
        "ranges": {"linear": {"lin": 2.0}, "combined_1_1": {"lin": 1.0}},
        "terrains": {"slopes": {"difficulty": 0.5}, "stairs": {"difficulty": 0.5}},
        "disturbances": "off",
        "falls": "first termination",
        "labels": list(labels),
        "checkpoints": [f"/runs/{label}.pt" for label in labels],
    }
    results = []
    for k, label in enumerate(labels):
        for t, terrain in enumerate(("slopes", "stairs")):
            for r, rng in enumerate(("linear", "combined_1_1")):
                value = base + k + 0.1 * t + 0.01 * r
                results.append(
                    {
                        "checkpoint": f"/runs/{label}.pt",
                        "label": label,
                        "variant": label,
                        "terrain": terrain,
                        "range": rng,
                        "lin_range": 2.0,
                        "ang_range": 0.0,
                        "lin_mse": value,
                        "ang_mse": value / 2,
                        "fall_rate": 0.25,
                        "counted_steps": 100,
                        "trials": 8,
                        "off_platform": 0.5,
                        "off_grid": 0.0,
                    }
                )
    return {"settings": settings, "results": results}


def test_columns_side_by_side_keep_their_own_cells_card_and_commit():
    a = _report(["gimloco"], card="CPU", commit="1" * 40, base=1.0)
    b = _report(["himloco", "ppo"], card="NVIDIA H100 80GB HBM3", commit="2" * 40, base=5.0)
    merged = table1.merge_reports([a, b])
    s = merged["settings"]
    assert s["labels"] == ["gimloco", "himloco", "ppo"]
    assert s["checkpoints"] == ["/runs/gimloco.pt", "/runs/himloco.pt", "/runs/ppo.pt"]
    assert s["columns"]["gimloco"]["card"] == "CPU" and s["columns"]["ppo"]["commit"] == "2" * 40
    assert s["card"] == "per column" and s["commit"] == "per column"
    assert len(merged["results"]) == 12
    cells = {(c["label"], c["terrain"], c["range"]): c["lin_mse"] for c in merged["results"]}
    assert cells[("gimloco", "stairs", "combined_1_1")] == pytest.approx(1.11)
    assert cells[("ppo", "slopes", "linear")] == pytest.approx(6.0)  # b's second column
    text = table1.format_table(merged)
    assert "gimloco: CPU, commit 1111111" in text and "ppo: NVIDIA H100 80GB HBM3, commit 2222222" in text
    slopes_linear = next(line for line in text.splitlines() if line.startswith("Slopes"))
    assert slopes_linear.split()[-6:] == ["1.000", "(25%)", "5.000", "(25%)", "6.000", "(25%)"]


def test_a_merged_report_merges_again_with_its_columns_cards():
    ab = table1.merge_reports([_report(["a"], commit="1" * 40), _report(["b"], card="GPU", commit="2" * 40)])
    abc = table1.merge_reports([ab, _report(["c"], commit="3" * 40)])
    assert abc["settings"]["labels"] == ["a", "b", "c"]
    cols = abc["settings"]["columns"]
    assert (cols["b"]["card"], cols["b"]["commit"], cols["c"]["commit"]) == ("GPU", "2" * 40, "3" * 40)


def test_one_card_and_commit_stay_single_and_labels_rename_columns():
    a, b = _report(["gimloco"]), _report(["gimloco"], base=2.0)
    with pytest.raises(ValueError, match=r"labels \['gimloco'\] repeat"):
        table1.merge_reports([a, b])
    with pytest.raises(ValueError, match="--labels has 1 labels: allowed one per column, 2 here"):
        table1.merge_reports([a, b], ["x"])
    merged = table1.merge_reports([a, b], ["seed 1", "seed 2"])
    assert merged["settings"]["labels"] == ["seed 1", "seed 2"]
    assert merged["settings"]["card"] == "CPU" and merged["settings"]["commit"] == "a" * 40
    assert {c["label"] for c in merged["results"]} == {"seed 1", "seed 2"}


@pytest.mark.parametrize(("change", "key"), [({"steps": 250}, "steps"), ({"seed": 2}, "seed")])
def test_another_protocol_is_refused_naming_the_setting(change, key):
    with pytest.raises(
        ValueError, match=rf"report 2 was evaluated under another protocol than the first: {key}"
    ):
        table1.merge_reports([_report(["a"]), _report(["b"], **change)])
    with pytest.raises(ValueError, match="--reports is empty"):
        table1.merge_reports([])


def test_seeds_may_differ_admits_other_evaluation_seeds_alone_and_keeps_each_columns_seed():
    one, two = _report(["gimloco"], seed=1), _report(["gimloco"], seed=2, base=1.5)
    refused = r"seed 2 \(first: 1\), grid_seeds \[2\] \(first: \[1\]\).*--seeds-may-differ"
    with pytest.raises(ValueError, match=refused):
        table1.merge_reports([one, two], ["seed 1", "seed 2"])
    merged = table1.merge_reports([one, two], ["seed 1", "seed 2"], seeds_may_differ=True)
    s = merged["settings"]
    assert s["seed"] == s["grid_seeds"] == "per column"
    assert (s["columns"]["seed 1"]["seed"], s["columns"]["seed 2"]["seed"]) == (1, 2)
    assert s["card"] == "CPU" and s["commit"] == "a" * 40
    text = table1.format_table(merged)
    assert "seed 1: CPU, commit aaaaaaa, seed 1; seed 2: CPU, commit aaaaaaa, seed 2" in text
    slopes_linear = next(line for line in text.splitlines() if line.startswith("Slopes"))
    assert slopes_linear.split()[-4:] == ["1.000", "(25%)", "1.500", "(25%)"]
    # the seeds only: another setting is still refused, and it is named
    with pytest.raises(ValueError, match=r"protocol than the first: steps 250 \(first: 500\)"):
        table1.merge_reports([one, _report(["b"], seed=2, steps=250)], seeds_may_differ=True)
    # one seed throughout stays one seed, and the footer does not repeat it per column
    same = table1.merge_reports([one, _report(["b"])], seeds_may_differ=True)
    assert same["settings"]["seed"] == 1 and "commit aaaaaaa, seed" not in table1.format_table(same)
    # a merged report merges again: its columns keep their seeds
    again = table1.merge_reports([merged, _report(["c"], seed=3)], seeds_may_differ=True)
    assert [c["seed"] for c in again["settings"]["columns"].values()] == [1, 2, 3]


def test_cli_reads_folders_and_writes_the_merged_files(tmp_path, capsys):
    for name, report in (("A", _report(["gimloco"])), ("B", _report(["himloco"], commit="b" * 40))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "table1.json").write_text(json.dumps(report))
    out = tmp_path / "AB"
    args = table1.MergeArgs(
        reports=(str(tmp_path / "A"), str(tmp_path / "B" / "table1.json")), out_dir=str(out)
    )
    table1.main(args)
    assert json.loads((out / "table1.json").read_text())["settings"]["labels"] == ["gimloco", "himloco"]
    rows = list(csv.DictReader((out / "table1.csv").open()))
    assert {(r["label"], r["commit"]) for r in rows} == {("gimloco", "a" * 40), ("himloco", "b" * 40)}
    assert "himloco" in (out / "table1.txt").read_text() and "TABLE I" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"is not a table1\.json"):
        table1.read_report(str(tmp_path / "missing"))
