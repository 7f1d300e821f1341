"""Unitree Go2 model: the MJCF path and the facts other packages need, stated once.

Joint order (MuJoCo qpos[7:], qvel[6:], ctrl, and the policy's 12-vector alike):
    FL_hip, FL_thigh, FL_calf, FR_hip, FR_thigh, FR_calf, RL_hip, RL_thigh, RL_calf, RR_hip, RR_thigh, RR_calf
"""

from pathlib import Path

import numpy as np

GO2_XML = Path(__file__).with_name("go2.xml")
"""The Go2 on a flat floor (geom "floor"); the env swaps the floor for its terrain heightfield."""

LEGS = ("FL", "FR", "RL", "RR")
JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
ACTUATOR_NAMES = tuple(f"{leg}_{part}" for leg in LEGS for part in ("hip", "thigh", "calf"))
FOOT_BODIES = tuple(f"{leg}_foot" for leg in LEGS)
FOOT_GEOMS = FOOT_BODIES
BASE_BODY = "base"
BASE_GEOM = "base"
LEG_COLLISION_GEOMS = tuple(f"{leg}_{part}" for leg in LEGS for part in ("thigh", "calf"))

DEFAULT_JOINT_POS = np.array(
    [0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5], dtype=np.float64
)
"""RL default angles q0 (rad), legged_gym / unitree_rl_gym Go2 config (docs/GO2.md)."""

TORQUE_LIMITS = np.array([23.7, 23.7, 45.43] * 4, dtype=np.float64)
"""N m; the MJCF's ctrlrange carries the same numbers."""

JOINT_RANGES = np.array(
    [[-1.0472, 1.0472], [-1.5708, 3.4907], [-2.7227, -0.83776]] * 2
    + [[-1.0472, 1.0472], [-0.5236, 4.5379], [-2.7227, -0.83776]] * 2,
    dtype=np.float64,
)
"""(12, 2) joint limits (rad), docs/GO2.md; the MJCF's joint ranges carry the same numbers."""

SDK_MOTOR_ORDER = tuple(
    f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")
)
"""The Go2's motor indices 0-11 in unitree_sdk2's LowCmd / LowState (its go2 JointIndex: FR, FL, RR,
RL x hip, thigh, calf), named as JOINT_NAMES names them."""

KP = 20.0
"""Nominal PD stiffness, N m / rad (legged_gym Go2)."""
KD = 0.5
"""Nominal PD damping, N m s / rad."""

SPAWN_HEIGHT = 0.33
"""Base z at which the feet just touch flat ground at the default angles (kinematics: 0.325-0.335)."""

NOMINAL_BASE_HEIGHT = 0.265
"""Base z standing still on flat ground under the PD law at q0 with KP, KD: measured in C MuJoCo with
the MJCF's solver options, 0.259-0.271 m over 1-5 s after the 7 cm sag from the spawn pose
(tests/test_go2.py checks it). The joints sag under the 15 kg body at Kp 20, hence below SPAWN_HEIGHT."""

TOTAL_MASS = 15.017
"""kg: base 6.921 + 4 x (hip 0.678 + thigh 1.152 + calf 0.154 + foot 0.04)."""
