"""Host reads of the device inside one PPO update, per variant, on the CPU: counts the calls of
Tensor.item / __bool__ / __float__ by call site, and the aten ops the update issues. On a GPU each
host read waits for the queue to drain. Evidence for the sync-free GIMPPO update (gimwarp/ppo.py).

    python scripts/probe_update_syncs.py [--variants gimloco himloco ppo] [--no-device-lr]
"""

import argparse
import collections
import traceback

import torch
import warp as wp
from rsl_rl.utils.utils import resolve_class

from gimwarp.config import replace
from gimwarp.env import Go2Env
from gimwarp.train_config import TrainConfig, apply_variant, rsl_rl_config

READS = ("item", "__bool__", "__float__")


def _algorithm(variant: str, device_lr: bool):
    tcfg = TrainConfig(variant=variant, num_steps_per_env=24)
    tcfg = apply_variant(replace(tcfg, **{"env.num_envs": 16, "env.terrain.kind": "flat"}))
    env = Go2Env(tcfg.env, device="cpu")
    rcfg = rsl_rl_config(tcfg)
    rcfg["multi_gpu"] = None
    rcfg["algorithm"]["device_lr"] = device_lr
    alg_class, _ = resolve_class(rcfg["algorithm"])
    alg = alg_class.construct_algorithm(env.get_observations(), env, rcfg, "cpu")
    alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(tcfg.num_steps_per_env):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    return alg


def _count_reads(fn) -> tuple[collections.Counter, torch.profiler.profile]:
    """Run fn with every Tensor host read counted by its call site, under the torch profiler."""
    sites = collections.Counter()
    originals = {name: getattr(torch.Tensor, name) for name in READS}

    def counting(name):
        def read(self, *a, **k):
            caller = traceback.extract_stack(limit=2)[0]
            sites[f"{caller.filename.split('site-packages/')[-1]}:{caller.lineno} {name}"] += 1
            return originals[name](self, *a, **k)

        return read

    for name in READS:
        setattr(torch.Tensor, name, counting(name))
    try:
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            fn()
    finally:
        for name, original in originals.items():
            setattr(torch.Tensor, name, original)
    return sites, prof


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["gimloco", "himloco", "ppo"])
    parser.add_argument("--no-device-lr", action="store_true", help="rsl-rl's own update loop")
    args = parser.parse_args()
    wp.config.quiet = True
    for variant in args.variants:
        alg = _algorithm(variant, device_lr=not args.no_device_lr)
        sites, prof = _count_reads(alg.update)
        aten = sum(e.count for e in prof.key_averages() if e.key.startswith("aten::"))
        print(f"{variant}: {aten} aten calls in one update; host reads by call site:")
        for site, n in sites.most_common():
            print(f"  {n:5d}  {site}")


if __name__ == "__main__":
    main()
