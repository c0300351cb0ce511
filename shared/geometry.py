"""Small rotation helpers shared by both sides. Quaternions are (w, x, y, z) everywhere (docs/paper_readings.md)."""

from __future__ import annotations

import math

import numpy as np


def rotation_from_quat_wxyz(quat) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); the quaternion is normalised first. (Four numbers: Python
    floats and one array at the end, a fraction of numpy's per-operation cost.)"""
    w, x, y, z = (float(v) for v in (quat.tolist() if isinstance(quat, np.ndarray) else quat))
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_angle(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    """Angle [rad] of the rotation R_a^T R_b, in [0, pi]."""
    cos = (np.trace(rot_a.T @ rot_b) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, float(cos))))


def quat_wxyz_from_rotation(rot, out: np.ndarray | None = None) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3) or its 9 entries, row-major (MuJoCo's mju_mat2Quat).
    ``out``: a float64 array of 4 to write into (no allocation, for per-tick callers), returned."""
    import mujoco

    if out is None:
        out = np.zeros(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
    return out
