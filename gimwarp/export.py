"""Export a trained policy for deployment: ONNX, TorchScript, and the GIM observer's matrices.

    python -m gimwarp.export --checkpoint logs/gimloco/<run>/model_1999.pt [--out-dir DIR]

The exported network maps ONE input vector, the concatenation of the actor's observation groups in
`input_layout` order (gimloco: o_t (45) then eta_T (450)), to the 12 joint-target actions (mean,
deterministic). The estimator runs inside it. The GIM update is NOT inside: eta_T is an input that
the robot computes each 50 Hz step from o_t with the matrices in gim.json (window form
eta_T = sum_i W[:, i] * o_{t-i} per channel, or the recursion eta = A eta + B o_t without window),
exactly as kernels/gim.py does in training. gim.json also records the observation scales, default
joint angles, action scale, PD gains and joint order the policy was trained with, and the whole
resolved training config, so that `python -m gimwarp.play --checkpoint DIR/policy.onnx` (and
`gimwarp.evaluate`) run the exported file itself (onnxruntime, CPU) in its training env.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os

import torch
from rsl_rl.utils.utils import resolve_class
from tensordict import TensorDict

from assets import go2
from gimwarp.cli import invalid
from gimwarp.config import mjcf_facts
from gimwarp.config_io import atomic_write_text, to_dict
from gimwarp.runner import load_checkpoint
from gimwarp.train_config import TrainConfig, rsl_rl_config, saved_train_config
from kernels.gim import gim_matrices, window_weights
from kernels.observations import NUM_ACTOR_OBS, NUM_CRITIC_OBS, NUM_ESTIMATOR_TARGET


def example_observations(cfg: TrainConfig, batch: int = 1) -> TensorDict:
    """Zero observations with the env's group shapes (builds models without an env)."""
    o = cfg.env.observations
    dims = {
        "policy": NUM_ACTOR_OBS,
        "critic": NUM_CRITIC_OBS,
        "gim": NUM_ACTOR_OBS * o.gim_dim,
        "history": NUM_ACTOR_OBS * o.history_length,
        "estimator_target": NUM_ESTIMATOR_TARGET,
    }
    return TensorDict({k: torch.zeros(batch, d) for k, d in dims.items()}, batch_size=[batch])


def build_actor(cfg: TrainConfig):
    """The actor model of a TrainConfig, on the CPU, untrained."""
    rcfg = rsl_rl_config(cfg)
    actor_class, actor_cfg = resolve_class(rcfg["actor"])
    return actor_class(example_observations(cfg), rcfg["obs_groups"], "actor", 12, **actor_cfg), rcfg


def load_actor(checkpoint: str):
    """(actor with trained weights, TrainConfig, rsl-rl config) from a checkpoint."""
    loaded = load_checkpoint(checkpoint, ("config", "actor_state_dict"))
    cfg = saved_train_config(loaded["config"])
    actor, rcfg = build_actor(cfg)
    actor.load_state_dict(loaded["actor_state_dict"])
    actor.eval()
    return actor, cfg, rcfg


class OnnxPolicy:
    """An exported policy.onnx run by onnxruntime, called like the actor: TensorDict of observation
    groups -> (B, 12) actions (torch, on the observations' device). The groups are concatenated in
    gim.json's `input_layout` order, as the exported graph expects."""

    def __init__(self, onnx_path: str, info: dict):
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise RuntimeError(f"{onnx_path!r}: running an ONNX policy needs onnxruntime") from err
        self.session = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
        self.groups = [name for name, _ in info["input_layout"]]
        self.input_name = self.session.get_inputs()[0].name

    def to(self, device) -> OnnxPolicy:
        return self  # onnxruntime's CPU provider; the observations are copied to the host per call

    def eval(self) -> OnnxPolicy:
        return self

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        x = torch.cat([obs[g] for g in self.groups], dim=-1)
        out = self.session.run(None, {self.input_name: x.detach().cpu().numpy().astype("float32")})[0]
        return torch.from_numpy(out).to(x.device)


def load_policy(path: str):
    """(policy callable on observation TensorDicts, TrainConfig) from a train.py checkpoint (.pt) or an
    exported policy.onnx with its gim.json beside it (which carries the resolved training config)."""
    if not os.path.isfile(path):
        raise invalid("--checkpoint", path, "an existing model_<it>.pt or policy.onnx")
    if not path.endswith(".onnx"):
        actor, cfg, _ = load_actor(path)
        return actor, cfg
    info_path = os.path.join(os.path.dirname(os.path.abspath(path)), "gim.json")
    if not os.path.isfile(info_path):
        raise ValueError(f"--checkpoint {path!r}: an ONNX policy needs its gim.json beside it ({info_path})")
    with open(info_path) as f:
        info = json.load(f)
    if "train_config" not in info:
        raise ValueError(f"{info_path}: no train_config (exported before it was recorded); re-export")
    cfg = saved_train_config(info["train_config"])
    return OnnxPolicy(path, info), cfg


def deployment_info(cfg: TrainConfig, rcfg: dict) -> dict:
    o = cfg.env.observations
    _, _, A, B = gim_matrices(o.gim_dim, o.gim_eigenvalue, o.gim_dt)
    example = example_observations(cfg)
    groups = rcfg["obs_groups"]["actor"]
    info = {
        "variant": cfg.variant,
        "input_layout": [[name, int(example[name].shape[1])] for name in groups],
        "output": "12 actions; joint target = default_joint_pos + action_scale * action",
        "joint_order": list(go2.JOINT_NAMES),
        "sdk_motor_order": list(go2.SDK_MOTOR_ORDER),
        "joint_range": go2.JOINT_RANGES.tolist(),
        "torque_limit": go2.TORQUE_LIMITS.tolist(),
        "motor_command": "per motor: q = joint target, dq = 0, kp, kd, tau = 0, every policy_dt",
        "default_joint_pos": go2.DEFAULT_JOINT_POS.tolist(),
        "action_scale": cfg.env.control.action_scale,
        "kp": cfg.env.control.kp,
        "kd": cfg.env.control.kd,
        "policy_dt": cfg.env.sim.decimation * mjcf_facts()[0],
        "observation": {
            "layout": "cmd*scale(3), ang_vel*scale(3), projected_gravity(3), (q-q0)*scale(12), qd*scale(12), "
            "previous_action(12)",
            "command_scale": list(o.command_scale),
            "ang_vel_scale": o.ang_vel_scale,
            "dof_pos_scale": o.dof_pos_scale,
            "dof_vel_scale": o.dof_vel_scale,
            "clip": o.clip,
        },
        "gim": {
            "channels": NUM_ACTOR_OBS,
            "dim": o.gim_dim,
            "eigenvalue": o.gim_eigenvalue,
            "window": o.gim_window,
            "dt": o.gim_dt,
            "layout": "channel-major: channel c at columns c*dim .. c*dim+dim-1; "
            + (
                "the state covers o_t..o_{t-T+1} (W)"
                if o.gim_window is not None
                else "the recursion eta = A eta + B o_t over every step since the reset"
            ),
            "reset": o.gim_reset_mode,
            "A": A.tolist(),
            "B": B.tolist(),
        },
    }
    if o.gim_window is not None:
        info["gim"]["W"] = window_weights(A, B, o.gim_window).tolist()
    # Everything else the policy was trained with (terrain, commands, rewards, randomisation): what
    # `gimwarp.play` / `gimwarp.evaluate` need to run the ONNX policy in its training env.
    info["train_config"] = to_dict(cfg)
    return info


def onnx_module(actor: torch.nn.Module) -> torch.nn.Module:
    """The actor's ONNX-exportable module. rsl-rl 5.5.1's models take a required `verbose` argument,
    5.5.2 dropped it; pyproject allows both (the GPU machine's stage has 5.5.1)."""
    if "verbose" in inspect.signature(actor.as_onnx).parameters:
        return actor.as_onnx(verbose=False)
    return actor.as_onnx()


def export_checkpoint(checkpoint: str, out_dir: str | None = None) -> list[str]:
    """Write policy.onnx, policy.pt (TorchScript) and gim.json beside the checkpoint (or in out_dir)."""
    actor, cfg, rcfg = load_actor(checkpoint)
    out_dir = out_dir or os.path.dirname(os.path.abspath(checkpoint))
    os.makedirs(out_dir, exist_ok=True)
    onnx_path = os.path.join(out_dir, "policy.onnx")
    jit_path = os.path.join(out_dir, "policy.pt")
    info_path = os.path.join(out_dir, "gim.json")
    onnx_model = onnx_module(actor)
    onnx_model.eval()
    tmp = onnx_path + ".tmp"
    torch.onnx.export(
        onnx_model,
        onnx_model.get_dummy_inputs(),
        tmp,
        export_params=True,
        opset_version=18,
        input_names=onnx_model.input_names,
        output_names=onnx_model.output_names,
        dynamo=False,
        # any batch: one robot on board, many envs in an evaluation
        dynamic_axes={name: {0: "batch"} for name in (*onnx_model.input_names, *onnx_model.output_names)},
    )
    info = deployment_info(cfg, rcfg)
    _add_onnx_metadata(tmp, info)
    os.replace(tmp, onnx_path)
    scripted = torch.jit.script(actor.as_jit())
    scripted.save(jit_path + ".tmp")
    os.replace(jit_path + ".tmp", jit_path)
    atomic_write_text(info_path, json.dumps(info, indent=1))
    return [onnx_path, jit_path, info_path]


def _add_onnx_metadata(path: str, info: dict) -> None:
    """The input layout and the joint order inside policy.onnx itself (onnxruntime's
    custom_metadata_map), for a policy.onnx that travels without its gim.json."""
    import onnx

    model = onnx.load(path)
    fields = {
        "gimwarp.variant": info["variant"],
        "gimwarp.input_layout": json.dumps(info["input_layout"]),
        "gimwarp.output": info["output"],
        "gimwarp.joint_order": json.dumps(info["joint_order"]),
        "gimwarp.policy_dt": str(info["policy_dt"]),
        "gimwarp.deployment": "gim.json beside this file: observation scales, GIM matrices, PD gains",
    }
    for key, value in fields.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.save(model, path)


@dataclasses.dataclass
class ExportArgs:
    checkpoint: str
    """A model_<it>.pt written by train.py."""
    out_dir: str | None = None
    """Folder for the exported files; None: beside the checkpoint."""


if __name__ == "__main__":
    import tyro

    args = tyro.cli(ExportArgs)
    for path in export_checkpoint(args.checkpoint, args.out_dir):
        print(path)
