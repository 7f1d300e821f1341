"""A Go2Env that records its roll-out, for the tests that recompute a tool's figures (Table I, the
play tool's plot and USD) from the env's own states rather than from the tool's outputs."""

import numpy as np

from gimwarp.env import Go2Env


def recording_env_class(records: list, move=None) -> type:
    """A Go2Env subclass; each instance appends its record (a dict) to `records`. It keeps the seed,
    dt, the command scale and the spawn positions; the base pose (Warp's buffers) after set-up and
    after every step; and per step the observation the policy acted on and its actions, then
    MuJoCo Warp's raw qpos / qvel and the dones and time-outs the step returned. move(env), if
    given, places robots before the first step."""

    class RecordingEnv(Go2Env):
        def __init__(self, cfg, device=None):
            super().__init__(cfg, device)
            self.rec = {
                "seed": cfg.seed,
                "dt": self.dt,
                "command_scale": np.asarray(cfg.observations.command_scale),
                "spawn": self.d.qpos.numpy()[:, :3].copy(),
            }
            for key in ("obs", "actions", "qpos", "qvel", "done", "time_out", "base_pos", "base_quat"):
                self.rec[key] = []
            records.append(self.rec)
            if move is not None:
                move(self)
            self._keep_pose()

        def _keep_pose(self):
            self.rec["base_pos"].append(self.base_pos.numpy().astype(np.float64))
            self.rec["base_quat"].append(self.base_quat.numpy().astype(np.float64))  # x, y, z, w

        def step(self, actions):
            self.rec["obs"].append(self.obs.clone())  # views the step overwrites
            self.rec["actions"].append(actions.detach().clone())
            obs, reward, done, extras = super().step(actions)
            self._keep_pose()
            self.rec["qpos"].append(self.d.qpos.numpy().astype(np.float64))
            self.rec["qvel"].append(self.d.qvel.numpy().astype(np.float64))
            self.rec["done"].append(done.cpu().numpy().astype(bool))
            self.rec["time_out"].append(extras["time_outs"].cpu().numpy().astype(bool))
            return obs, reward, done, extras

    return RecordingEnv
