"""N Go2s standing under the PD law in MuJoCo Warp: the smallest end-to-end check that physics +
project kernels work on a device (no learning stack involved).

    python -m gimwarp.stand --num-envs 4096 --seconds 5 --device cuda
"""

from __future__ import annotations

import dataclasses
import time

import mujoco
import mujoco_warp as mjw
import numpy as np
import warp as wp

from assets import go2
from gimwarp.cli import check_int, check_positive, resolve_device
from kernels.control import pd_torque


@dataclasses.dataclass
class StandConfig:
    num_envs: int = 64
    """Number of simulated robots (MuJoCo Warp worlds)."""
    seconds: float = 2.0
    """Simulated time per robot, in seconds."""
    decimation: int = 4
    """Physics steps per policy step (the PD targets are held over these)."""
    device: str | None = None
    """Warp device ("cpu", "cuda", "cuda:1"); None picks CUDA when present, else CPU."""


class StandingGo2:
    """A batch of Go2s on flat ground, held at the default pose by the project's PD kernel."""

    def __init__(self, num_envs: int, device: str | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.device = wp.get_device(device)
        self.mjm = mujoco.MjModel.from_xml_path(str(go2.GO2_XML))
        mjd = mujoco.MjData(self.mjm)
        mujoco.mj_resetDataKeyframe(self.mjm, mjd, self.mjm.key("home").id)
        mujoco.mj_forward(self.mjm, mjd)
        n, nj = num_envs, len(go2.JOINT_NAMES)
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(self.mjm)
            # 4 Newton iterations are a deliberate budget (see go2.xml): hitting it is not news.
            self.m.opt.warn_overflow &= ~(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
            # 4 foot contacts per world standing; 16 leaves room for knees and base touching down.
            self.d = mjw.put_data(self.mjm, mjd, nworld=n, nconmax=16, njmax=96)
            f32 = np.float32
            self.default_qpos = wp.array(go2.DEFAULT_JOINT_POS.astype(f32))
            self.torque_limit = wp.array(go2.TORQUE_LIMITS.astype(f32))
            self.action = wp.zeros((n, nj), dtype=float)
            self.delay = wp.zeros(n, dtype=int)
            self.kp = wp.full((n, nj), go2.KP, dtype=float)
            self.kd = wp.full((n, nj), go2.KD, dtype=float)
            self.strength = wp.ones((n, nj), dtype=float)
        self.graph = None

    def _substep(self, substep: int):
        pd_torque(
            substep,
            7,
            6,
            0.25,
            self.default_qpos,
            self.torque_limit,
            self.action,
            self.action,
            self.delay,
            self.kp,
            self.kd,
            self.strength,
            self.d.qpos,
            self.d.qvel,
            self.d.ctrl,
        )
        mjw.step(self.m, self.d)

    def _policy_step(self, decimation: int):
        for s in range(decimation):
            self._substep(s)

    def run(self, policy_steps: int, decimation: int) -> None:
        """Advance every world by `policy_steps * decimation` physics steps (a CUDA graph on GPU)."""
        with wp.ScopedDevice(self.device):
            if self.device.is_cuda:
                if self.graph is None:
                    self._policy_step(decimation)  # compile and load every kernel before capture
                    with wp.ScopedCapture() as capture:
                        self._policy_step(decimation)
                    self.graph = capture.graph
                    policy_steps -= 1  # the eager step ran; the captured one was recorded, not run
                for _ in range(max(policy_steps, 0)):
                    wp.capture_launch(self.graph)
            else:
                for _ in range(policy_steps):
                    self._policy_step(decimation)
            wp.synchronize_device()

    def base_height(self) -> np.ndarray:
        """(num_envs,) base z in metres."""
        return self.d.qpos.numpy()[:, 2].copy()

    def base_tilt_deg(self) -> np.ndarray:
        """(num_envs,) angle between the base z axis and the world z axis, in degrees."""
        quat = self.d.qpos.numpy()[:, 3:7]
        x, y = quat[:, 1], quat[:, 2]
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)
        return np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0)))


def main(cfg: StandConfig) -> None:
    check_int("--num-envs", cfg.num_envs, 1)
    check_positive("--seconds", cfg.seconds)
    check_int("--decimation", cfg.decimation, 1)
    resolve_device(cfg.device)
    t0 = time.perf_counter()
    sim = StandingGo2(cfg.num_envs, cfg.device)
    policy_steps = max(round(cfg.seconds / (sim.mjm.opt.timestep * cfg.decimation)), 1)
    sim.run(2, cfg.decimation)  # JIT compilation (and graph capture on CUDA)
    t1 = time.perf_counter()
    sim.run(policy_steps, cfg.decimation)
    t2 = time.perf_counter()
    physics_steps = policy_steps * cfg.decimation * cfg.num_envs
    h, tilt = sim.base_height(), sim.base_tilt_deg()
    print(
        f"device {sim.device} ({sim.device.name}), num_envs {cfg.num_envs}, "
        f"{policy_steps} policy steps x decimation {cfg.decimation}"
    )
    print(f"start-up (model build + JIT) {t1 - t0:.1f} s; simulated {cfg.seconds:.2f} s in {t2 - t1:.2f} s")
    rate = physics_steps / (t2 - t1)
    print(f"physics steps/s {rate:,.0f}   env steps/s {rate / cfg.decimation:,.0f}")
    nominal = go2.NOMINAL_BASE_HEIGHT
    print(f"base height mean {h.mean():.4f} m (nominal {nominal}), max tilt {tilt.max():.2f} deg")


if __name__ == "__main__":
    import tyro

    main(tyro.cli(StandConfig))
