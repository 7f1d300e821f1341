"""The exported policy on the robot: raw sensor values in, joint position targets out, at 50 Hz.

    from gimwarp.deploy import Go2Controller
    ctrl = Go2Controller("results/training/gimloco_grid_s1")  # policy.onnx + gim.json (gimwarp.export)
    ctrl.reset()                                              # at start-up, and after any pause
    q_target = ctrl.step(command, ang_vel, gravity, q, qd)    # every 20 ms; send to the PD loop

Only numpy and onnxruntime: it runs on the robot's computer without Warp, MuJoCo or torch. What
the env computes on the GPU for the policy, this does on the host, for a batch of robots (one on
the real Go2), from gim.json alone:
- the one-step observation o_t (45): command x scale, base angular velocity (base frame, rad/s) x
  scale, projected gravity (base frame, unit), (q - q0) x scale, qd x scale, previous action;
  clipped; no noise (the noise is a training-time augmentation);
- the actor's other input groups: the GIM state eta_T (window form sum_i W[:, i] o_{t-i} over a
  ring of the last T observations, or the recursion eta = A eta + B o_t without a window), or the
  stacked history of the HIMloco variants (newest first); both restart at `reset` the way the
  env restarts them ("hold": as if the first observation had always been there; "zero");
- the action, clipped, and the joint target q0 + action_scale x action, clipped to the joint
  ranges, for a PD loop with gim.json's kp / kd (the Go2's motor controller takes them directly:
  LowCmd's q = the target, dq = 0, kp, kd, tau = 0 gives the training law kp (q* - q) - kd qd).
Call `step` every policy_dt (20 ms): the GIM state advances one training step per call.

Joint order is gim.json's `joint_order` (the MJCF's FL, FR, RL, RR; hip, thigh, calf). unitree_sdk2
indexes the Go2's motors FR, FL, RR, RL: `from_sdk` maps LowState's q / dq to the policy's order,
`to_sdk` the targets back (the same swap both ways).

Bad input raises ValueError naming the argument before any state changes: a wrong shape, a
non-finite value (a NaN sensor reading would otherwise stay in the previous action and the GIM
state, and every later target would be NaN), a gravity vector that is not unit length (the raw
accelerometer in m/s^2, say). The caller then holds the robot (damping) and calls `reset` once
the sensors read again. tests/test_deploy.py checks every input group and action against the env
and the trained actor on the same states.
"""

from __future__ import annotations

import json
import os

import numpy as np

from assets import go2

NUM_OBS = 45

_SDK_TO_POLICY = np.array([go2.SDK_MOTOR_ORDER.index(name) for name in go2.JOINT_NAMES])
_POLICY_TO_SDK = np.array([go2.JOINT_NAMES.index(name) for name in go2.SDK_MOTOR_ORDER])


def from_sdk(x) -> np.ndarray:
    """unitree_sdk2 motor order (last axis, 12) -> the policy's joint order (gim.json's joint_order)."""
    return np.asarray(x)[..., _SDK_TO_POLICY]


def to_sdk(x) -> np.ndarray:
    """The policy's joint order (last axis, 12) -> unitree_sdk2's motor order, for LowCmd."""
    return np.asarray(x)[..., _POLICY_TO_SDK]


class Go2Controller:
    """Batched controller of `num_robots` robots from an exported policy folder."""

    def __init__(self, export_dir: str, num_robots: int = 1):
        info_path = os.path.join(export_dir, "gim.json")
        onnx_path = os.path.join(export_dir, "policy.onnx")
        for p in (info_path, onnx_path):
            if not os.path.isfile(p):
                raise ValueError(
                    f"export_dir {export_dir!r}: {os.path.basename(p)} is missing (gimwarp.export)"
                )
        with open(info_path) as f:
            info = json.load(f)
        import onnxruntime as ort

        self.session = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.layout = [(name, int(size)) for name, size in info["input_layout"]]
        o = info["observation"]
        self.obs_scale = np.concatenate(
            [
                np.asarray(o["command_scale"], dtype=np.float64),
                np.full(3, o["ang_vel_scale"]),
                np.ones(3),
                np.full(12, o["dof_pos_scale"]),
                np.full(12, o["dof_vel_scale"]),
                np.ones(12),
            ]
        )
        self.obs_clip = float(o["clip"])
        self.default_q = np.asarray(info["default_joint_pos"], dtype=np.float64)
        self.action_scale = float(info["action_scale"])
        self.action_clip = float(info["train_config"]["env"]["control"]["clip_actions"])
        self.kp, self.kd, self.dt = float(info["kp"]), float(info["kd"]), float(info["policy_dt"])
        self.joint_order = list(info["joint_order"])
        if self.joint_order != list(go2.JOINT_NAMES):
            raise ValueError(f"{info_path}: joint_order {self.joint_order} is not {list(go2.JOINT_NAMES)}")
        # exports before the joint ranges were recorded: the model's (the same numbers)
        self.joint_range = np.asarray(info.get("joint_range", go2.JOINT_RANGES), dtype=np.float64)
        g = info["gim"]
        self.gim_dim, self.gim_window, self.gim_reset = int(g["dim"]), g["window"], g["reset"]
        self.A, self.B = np.asarray(g["A"]), np.asarray(g["B"])
        self.W = np.asarray(g["W"]) if self.gim_window is not None else None
        self.history_length = int(info["train_config"]["env"]["observations"]["history_length"])
        self.num_robots = num_robots
        n = num_robots
        # GIM: a ring of the last T observations (window) or the recursion state (no window).
        ring = self.gim_window if self.gim_window is not None else 1
        self._ring = np.zeros((n, ring, NUM_OBS))
        self._head = 0
        self._eta = np.zeros((n, NUM_OBS, self.gim_dim))
        self._history = np.zeros((n, self.history_length, NUM_OBS))
        self.action = np.zeros((n, 12))
        """The last action (the next observation's "previous action")."""
        self._pending_reset = np.ones(n, dtype=bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restart the robots of `mask` (all when None): previous action zero, GIM state and history
        rebuilt from the next observation."""
        mask = np.ones(self.num_robots, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.action[mask] = 0.0
        self._pending_reset |= mask

    def _sensor(self, name: str, x, width: int) -> np.ndarray:
        """`x` as (num_robots, width) float64; (width,) is taken for a single robot."""
        a = np.asarray(x, dtype=np.float64)
        n = self.num_robots
        if a.shape == (width,) and n == 1:
            a = a[None]
        if a.shape != (n, width):
            raise ValueError(f"{name}: shape {a.shape}, expected ({n}, {width}) for num_robots={n}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(
                f"{name}: non-finite value for robot(s) {np.flatnonzero(bad).tolist()}; nothing was "
                "updated: hold the robot and call reset() once the sensors read again"
            )
        return a

    def observation(self, command, ang_vel, gravity, q, qd) -> np.ndarray:
        """The one-step observation o_t (num_robots, 45), clipped, without noise."""
        command = self._sensor("command", command, 3)
        ang_vel = self._sensor("ang_vel", ang_vel, 3)
        gravity = self._sensor("gravity", gravity, 3)
        q = self._sensor("q", q, 12)
        qd = self._sensor("qd", qd, 12)
        norm = np.linalg.norm(gravity, axis=1)
        if np.any(np.abs(norm - 1.0) > 0.05):
            raise ValueError(
                f"gravity: norms {np.round(norm, 3).tolist()}; expected the unit gravity direction in "
                "the base frame (projected_gravity(imu quaternion)), not the accelerometer"
            )
        raw = np.concatenate([command, ang_vel, gravity, q - self.default_q, qd, self.action], axis=1)
        return np.clip(raw * self.obs_scale, -self.obs_clip, self.obs_clip)

    def _update_gim(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        if self.gim_window is None:
            if self.gim_reset == "hold":  # steady state of a constant input: (I - A)^{-1} B y0
                steady = np.linalg.solve(np.eye(self.gim_dim) - self.A, self.B)
                self._eta[fresh] = obs[fresh, :, None] * steady
            else:
                self._eta[fresh] = 0.0
            self._eta = np.einsum("ij,ncj->nci", self.A, self._eta) + obs[:, :, None] * self.B
            return self._eta.reshape(self.num_robots, -1)
        T = self.gim_window
        self._head = (self._head + 1) % T
        self._ring[:, self._head] = obs
        if fresh.any():
            self._ring[fresh] = obs[fresh, None, :] if self.gim_reset == "hold" else 0.0
            self._ring[fresh, self._head] = obs[fresh]
        ages = (self._head - np.arange(T)) % T  # ring slot of age i
        eta = np.einsum("ji,nic->ncj", self.W, self._ring[:, ages])  # (n, channel, dim)
        return eta.reshape(self.num_robots, -1)

    def _update_history(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        self._history[:, 1:] = self._history[:, :-1].copy()
        self._history[:, 0] = obs
        self._history[fresh] = obs[fresh, None, :]
        return self._history.reshape(self.num_robots, -1)

    def inputs(self, command, ang_vel, gravity, q, qd) -> dict[str, np.ndarray]:
        """Advance the observers by one step and return every input group (policy, gim, history)."""
        obs = self.observation(command, ang_vel, gravity, q, qd)
        fresh = self._pending_reset.copy()
        self._pending_reset[:] = False
        return {
            "policy": obs,
            "gim": self._update_gim(obs, fresh),
            "history": self._update_history(obs, fresh),
        }

    def step(self, command, ang_vel, gravity, q, qd) -> np.ndarray:
        """One 50 Hz step: sensors -> joint position targets (num_robots, 12), in gim.json's order.

        command (vx m/s, vy m/s, wz rad/s); ang_vel: base angular velocity in the base frame (rad/s);
        gravity: the unit gravity vector in the base frame (0, 0, -1 when level); q (rad), qd
        (rad/s): joint positions and velocities."""
        return self.act(self.inputs(command, ang_vel, gravity, q, qd))

    def act(self, groups: dict[str, np.ndarray]) -> np.ndarray:
        """The policy on `inputs`' groups: joint position targets; keeps the action for the next step."""
        x = np.concatenate([groups[name] for name, _ in self.layout], axis=1).astype(np.float32)
        action = self.session.run(None, {self.input_name: x})[0].astype(np.float64)
        bad = ~np.isfinite(action).all(axis=1)
        if bad.any():  # not kept: it would come back as the next observation's previous action
            raise ValueError(
                f"policy: non-finite action for robot(s) {np.flatnonzero(bad).tolist()}; hold the robot "
                "and call reset()"
            )
        self.action = np.clip(action, -self.action_clip, self.action_clip)
        # In simulation the joint limits stop a target past them; on the robot the motor would push
        # into its hard stop at kp x the excess.
        target = self.default_q + self.action_scale * self.action
        return np.clip(target, self.joint_range[:, 0], self.joint_range[:, 1])


def projected_gravity(quat_wxyz) -> np.ndarray:
    """Unit gravity in the base frame from the IMU's orientation quaternion (w, x, y, z), batched."""
    q = np.reshape(np.asarray(quat_wxyz, dtype=np.float64), (-1, 4))
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if not np.all(np.abs(norm - 1.0) < 0.05):
        raise ValueError(f"quat_wxyz: norms {np.round(norm[:, 0], 3).tolist()}; expected unit quaternions")
    w, x, y, z = (q / norm).T  # a unit quaternion's rounding: the result stays unit length
    # R^T (0, 0, -1): minus the third row of R
    return -np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)
