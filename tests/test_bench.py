"""The benchmark scripts run end to end on Warp's CPU device and report well-formed figures (the
figures themselves are GPU measurements in NOTES.md; nothing here is timed against a threshold)."""

import json
import math

import numpy as np
import pytest


def _positive(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_env_bench_reports_every_column(tmp_path):
    from gimwarp import bench

    out = tmp_path / "bench.json"
    cfg = bench.BenchConfig(
        device="cpu",
        num_envs=(8,),
        steps=3,
        warmup=2,
        repeats=3,
        startup=False,
        resolution=0.1,
        njmax=80,
        json_out=str(out),
    )
    (row,) = bench.main(cfg)
    blocks = row["ms_env_step_blocks"]
    assert len(blocks) == 3 and all(_positive(b) for b in blocks)
    assert row["ms_env_step"] == sorted(blocks)[1]  # the median block is the figure
    assert row["load_avg_1min"] >= 0.0 and row["gpu_sm_clock_mhz"] is None  # no GPU clock on the CPU
    for key in ("env_steps_per_s", "raw_env_steps_per_s", "ms_env_step", "ms_raw_physics", "ms_physics"):
        assert _positive(row[key]), key
    assert row["ms_kernels"] >= 0.0 and row["ms_torch"] >= 0.0
    assert row["raw_physics_steps_per_s"] == pytest.approx(4 * row["raw_env_steps_per_s"])  # decimation 4
    assert row["share_of_raw"] == pytest.approx(row["env_steps_per_s"] / row["raw_env_steps_per_s"])
    assert 0.0 < row["contacts_per_env"] <= 24.0  # robots on the ground, within sim.nconmax
    assert 0.0 < row["raw_contacts_per_env"] <= 24.0  # the ceiling's own collision, counted apart
    # the remainder closes the sum: the wall-clock step = the stages + what lies between them
    parts = row["ms_physics"] + row["ms_kernels"] + row["ms_torch"] + row["ms_remainder"]
    assert parts == pytest.approx(row["ms_env_step"])
    assert row["njmax"] == 80 and 0 < row["max_constraint_rows"] <= 80
    assert json.loads(out.read_text())["rows"][0]["num_envs"] == 8


def test_startup_alone_builds_no_env_in_the_process(tmp_path, monkeypatch, capsys):
    """--no-throughput: the two start-up processes only (stood in for here: a cold one takes
    minutes on this CPU), printed and written, no table row."""
    from gimwarp import bench

    calls = []

    def fake_startup(n, terrain, device, cache, workers=None):
        calls.append((n, terrain, device, cache))
        return {
            "imports": 0.5,
            "device": 0.5,
            "terrain": 0.5,
            "scene": 0.5,
            "model": 2.0,
            "precompile": 1.5,
            "precompile_modules": 7,
            "first_reset": 0.25,
            "total": 9.0 - len(calls),
            "first_step": 0.25,
            "slowest_modules": [["mod_a", 1.25], ["mod_b", 1.0]],
            "imports_by_package": [["torch", 0.375], ["warp", 0.125]],
        }

    monkeypatch.setattr(bench, "_startup_subprocess", fake_startup)
    monkeypatch.setattr(bench, "measure", lambda *a, **k: pytest.fail("measured the throughput"))
    out = tmp_path / "bench.json"
    rows = bench.main(bench.BenchConfig(device="cpu", num_envs=(8,), throughput=False, json_out=str(out)))
    assert rows == []
    (cold_call, warm_call) = calls
    assert cold_call[:3] == (8, "grid", "cpu") and cold_call[3] == warm_call[3]  # one cache, cold then warm
    startup = json.loads(out.read_text())["startup"]
    assert startup["cold"]["total"] == 8.0 and startup["warm"]["total"] == 7.0
    printed = capsys.readouterr().out
    # every phase named, the rest the total's remainder (phases sum to 6.0 s here)
    assert (
        "start-up (cold Warp and CUDA caches, num_envs 8): 8.0 s = imports 0.5 s + device 0.5 s + "
        "terrain 0.5 s + scene 0.5 s + model 2.0 s + parallel compile (7 modules, workers default) "
        "1.5 s + first reset 0.2 s + first steps (JIT, capture) 0.2 s + rest 2.0 s\n"
        "  imports by package: torch 0.4 s, warp 0.1 s\n"
        "  slowest modules: mod_a 1.2 s, mod_b 1.0 s"
    ) in printed
    assert "start-up (warm Warp and CUDA caches, num_envs 8): 7.0 s" in printed
    assert "+ rest 1.0 s" in printed


def test_import_times_add_up_by_package():
    """A real `python -X importtime` report: every module's own time goes to its top-level package,
    and the packages add up to the outermost imports' cumulative times (the report's own total)."""
    import subprocess
    import sys

    from gimwarp import bench

    code = "import json, email.message, xml.dom.minidom"
    report = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True, check=True
    ).stderr
    lines = report.splitlines()
    rows = [r.split("|") for r in lines if r.startswith("import time:") and "cumulative" not in r]
    outermost = [int(c) for _, c, name in rows if not name.startswith("  ")]  # one space: depth 0
    by_package = bench.import_seconds_by_package(report + "\nunrelated line | 1 | x\n")
    assert {"json", "email", "xml"} <= set(by_package)
    # each column is rounded to whole microseconds on its own: up to 1 us apart per line
    assert sum(by_package.values()) == pytest.approx(sum(outermost) * 1e-6, abs=len(rows) * 1e-6)


def test_machine_load_reads_the_gpu_clock_of_the_device(monkeypatch):
    """nvidia-smi's SM clock of the bench's device (stood in for: no GPU here); None when it gives
    no number."""
    import subprocess
    import types

    from gimwarp import bench

    calls = []

    def fake_run(cmd, **kwargs):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, stdout=reply, stderr="")

    monkeypatch.setattr(bench.shutil, "which", lambda name: "/usr/bin/" + name)
    monkeypatch.setattr(bench.subprocess, "run", fake_run)
    gpu = types.SimpleNamespace(is_cuda=True, ordinal=1)
    reply = "1980\n"
    load = bench.machine_load(gpu)
    assert load["gpu_sm_clock_mhz"] == 1980 and load["load_avg_1min"] >= 0.0
    assert calls[0][0] == "nvidia-smi" and calls[0][-2:] == ["-i", "1"]
    reply = "[N/A]\n"
    assert bench.machine_load(gpu)["gpu_sm_clock_mhz"] is None


def test_raw_ceiling_runs_the_envs_solver_settings():
    """The raw-physics ceiling's model (MuJoCo Warp's collision of every geom) differs from the env's
    in collision alone: same time step, solver, iterations and buffer sizes."""
    from gimwarp import bench
    from gimwarp.env import Go2Env

    env = Go2Env(bench.env_config(4, "grid", resolution=0.1, njmax=80), device="cpu")
    raw = env.put_physics_model(mujoco_warp_collision=True)
    for name in ("timestep", "tolerance", "solver", "iterations", "ls_iterations", "cone", "integrator"):
        a, b = getattr(raw.opt, name), getattr(env.m.opt, name)
        a, b = (x.numpy() if hasattr(x, "numpy") else x for x in (a, b))
        np.testing.assert_array_equal(a, b, err_msg=name)
    for name in ("geom_friction", "body_mass", "body_ipos"):  # the same randomised robots
        np.testing.assert_array_equal(getattr(raw, name).numpy(), getattr(env.m, name).numpy(), err_msg=name)


def test_env_bench_config_builds_the_requested_scene():
    from gimwarp import bench

    cfg = bench.env_config(
        16, "grid", leg_collisions=False, resolution=0.1, nconmax=12, njmax=64, hfield_guard=False
    )
    assert cfg.num_envs == 16 and cfg.terrain.grid.resolution == 0.1 and not cfg.sim.leg_collisions
    assert (cfg.sim.nconmax, cfg.sim.njmax) == (12, 64) and not cfg.sim.guard_hfield_contacts
    assert bench.env_config(16, "grid").sim.guard_hfield_contacts


def test_learning_bench_times_each_variant(tmp_path):
    from gimwarp import bench_learning

    out = tmp_path / "learning.json"
    cfg = bench_learning.BenchLearningConfig(
        device="cpu",
        num_envs=8,
        num_steps_per_env=4,
        iterations=1,
        variants=("gimloco", "ppo"),
        json_out=str(out),
    )
    rows = bench_learning.main(cfg)
    assert [r["variant"] for r in rows] == ["gimloco", "ppo"]
    for r in rows:
        assert _positive(r["collection_s"]) and _positive(r["learning_s"])
        assert r["env_steps_per_s_total"] == pytest.approx(8 * 4 / (r["collection_s"] + r["learning_s"]))
    assert len(json.loads(out.read_text())["rows"]) == 2


def test_gim_bench_prints_its_table(capsys):
    import tyro

    from kernels import bench_gim

    argv = ["--device", "cpu", "--num-envs", "8", "--graph-steps", "2", "--minibatch", "32"]
    argv += ["--learn-iters", "1", "--physics-mjcf", "assets/go2/go2.xml"]
    bench_gim.main(tyro.cli(bench_gim.BenchGIMConfig, args=argv))
    text = capsys.readouterr().out
    (row,) = [line for line in text.splitlines() if line.strip().startswith("8 |")]
    cells = [float(c.strip().rstrip("%")) for c in row.split("|")]
    assert len(cells) == 7 and all(c > 0 for c in cells[1:])
    assert "TCN / GIM-MLP" in text
