"""Per-iteration collection and learning time of each variant, measured in one run (Table IV).

    python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 3
    python -m gimwarp.bench_learning --device cpu --num-envs 16 --iterations 1 --variants gimloco ppo

For each variant: the same env (num_envs, 24 steps per env), rsl-rl PPO through gimwarp's GIMPPO,
one untimed warm-up iteration (JIT, graph capture, cuDNN autotuning), then `iterations` timed
ones. Collection = policy inference + env steps + storage; learning = returns + PPO epochs (+ the
estimator step per minibatch), the split of rsl-rl's runner. Both are synchronised on the device
before the clock is read. End to end = num_envs x steps / (collection + learning), issue 6's
figure; the training loop's logger (a few tensor ops per step, one read per iteration) and its
checkpoints are not in it.
"""

from __future__ import annotations

import dataclasses
import json
import time

import torch

from gimwarp.cli import check_choice, check_int, invalid, resolve_device
from gimwarp.config import TERRAIN_KINDS, replace
from gimwarp.train_config import VARIANTS, TrainConfig, apply_variant, rsl_rl_config, set_tf32


@dataclasses.dataclass
class BenchLearningConfig:
    device: str | None = None
    """Warp / torch device; None: CUDA when present."""
    num_envs: int = 4096
    """Parallel envs."""
    num_steps_per_env: int = 24
    """Rollout length."""
    iterations: int = 3
    """Timed iterations per variant (after one warm-up)."""
    variants: tuple[str, ...] = VARIANTS
    """Variants to measure."""
    terrain: str = "grid"
    """"grid" or "flat"."""
    device_lr: bool = True
    """GIMPPO's sync-free update; False: rsl-rl's own update loop (4 host reads per minibatch),
    to measure what the sync-free one saves."""
    cuda_graph: bool = True
    """Replay each minibatch step of the sync-free update as a CUDA graph (ppo.cuda_graph, on in
    training by default); --no-cuda-graph times the eager update."""
    tf32: bool = True
    """TF32 tensor cores for float32 matmuls and cuDNN convolutions alike (TrainConfig.tf32_matmul,
    on in training by default); --no-tf32: both in full float32."""
    json_out: str | None = None
    """Also write the table as JSON."""


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure_variant(variant: str, cfg: BenchLearningConfig) -> dict:
    from rsl_rl.utils.utils import resolve_class

    from gimwarp.env import Go2Env

    tcfg = TrainConfig(variant=variant, num_steps_per_env=cfg.num_steps_per_env)
    tcfg = replace(tcfg, **{"env.num_envs": cfg.num_envs, "env.terrain.kind": cfg.terrain})
    tcfg = apply_variant(tcfg)
    set_tf32(cfg.tf32)
    env = Go2Env(tcfg.env, device=cfg.device)
    device = torch.device(env.device)
    rcfg = rsl_rl_config(tcfg)
    rcfg["multi_gpu"] = None
    rcfg["algorithm"]["device_lr"] = cfg.device_lr
    rcfg["algorithm"]["cuda_graph"] = cfg.cuda_graph
    alg_class, _ = resolve_class(rcfg["algorithm"])
    alg = alg_class.construct_algorithm(env.get_observations(), env, rcfg, str(device))
    alg.train_mode()
    obs = env.get_observations()
    collect, learn = [], []
    for it in range(cfg.iterations + 1):
        _sync(device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            for _ in range(cfg.num_steps_per_env):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
        _sync(device)
        t1 = time.perf_counter()
        with torch.inference_mode():
            alg.compute_returns(obs)
        alg.update()
        _sync(device)
        t2 = time.perf_counter()
        if it > 0:  # iteration 0 compiles kernels, captures the graph and tunes cuDNN
            collect.append(t1 - t0)
            learn.append(t2 - t1)
    c, lt = sum(collect) / len(collect), sum(learn) / len(learn)
    steps = cfg.num_envs * cfg.num_steps_per_env
    return {
        "variant": variant,
        "cuda_graph": bool(getattr(alg, "cuda_graph", False)),
        "tf32": bool(torch.backends.cuda.matmul.allow_tf32),
        "collection_s": c,
        "learning_s": lt,
        "env_steps_per_s_total": steps / (c + lt),
        "env_steps_per_s_collection": steps / c,
    }


def main(cfg: BenchLearningConfig) -> list[dict]:
    check_int("--num-envs", cfg.num_envs, 1)
    check_int("--num-steps-per-env", cfg.num_steps_per_env, 1)
    check_int("--iterations", cfg.iterations, 1)
    if not cfg.variants:
        raise invalid("--variants", cfg.variants, f"one or more of {list(VARIANTS)}")
    for v in cfg.variants:
        check_choice("--variants", v, VARIANTS)
    check_choice("--terrain", cfg.terrain, TERRAIN_KINDS)
    device = resolve_device(cfg.device)
    cfg = dataclasses.replace(cfg, device=str(device))
    name = torch.cuda.get_device_name(device.ordinal) if device.is_cuda else "CPU"
    print(
        f"gimwarp.bench_learning  device {name}  num_envs {cfg.num_envs}  steps/env {cfg.num_steps_per_env}  "
        f"timed iterations {cfg.iterations}  torch {torch.__version__}  "
        f"update {'sync-free (GIMPPO)' if cfg.device_lr else 'rsl-rl loop'}"
        f"{' as CUDA graphs' if cfg.cuda_graph and cfg.device_lr else ''}"
        f"{', TF32 matmuls' if cfg.tf32 else ''}"
    )
    rows = []
    for variant in cfg.variants:
        row = measure_variant(variant, cfg)
        rows.append(row)
        print(
            f"{variant:>22}  collection {row['collection_s']:7.3f} s  learning {row['learning_s']:7.3f} s  "
            f"end-to-end {row['env_steps_per_s_total']:>10,.0f} env steps/s",
            flush=True,
        )
    by_name = {r["variant"]: r for r in rows}
    if "gimloco" in by_name and "himloco" in by_name:
        ratio = by_name["gimloco"]["learning_s"] / by_name["himloco"]["learning_s"]
        print(f"learning time gimloco / himloco = {ratio:.2f}")
    if "gimloco" in by_name and "himloco_tcn" in by_name:
        print(
            f"learning time himloco_tcn / gimloco = "
            f"{by_name['himloco_tcn']['learning_s'] / by_name['gimloco']['learning_s']:.1f}"
        )
    if cfg.json_out:
        with open(cfg.json_out, "w") as f:
            json.dump({"device": name, "config": dataclasses.asdict(cfg), "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BenchLearningConfig))
