"""
Test helper: rotation matrices and quaternions built independently of flexbalance.imu.frames.

The expected IMU messages of the decoder tests are made from these, so the tests do not check
the quaternion code against itself.
"""

import math

import numpy as np


def rot(axis, angle):
    """Return the rotation matrix about a principal axis ``'x'``, ``'y'`` or ``'z'`` (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    return {
        'x': np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        'y': np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        'z': np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def matrix_to_quaternion(R):
    """Return ``(w, x, y, z)`` of a rotation matrix (Shepperd's method)."""
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        return np.array(
            [s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * math.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
    q = np.empty(4)
    q[0] = (R[k, j] - R[j, k]) / s
    q[1 + i] = s / 4
    q[1 + j] = (R[j, i] + R[i, j]) / s
    q[1 + k] = (R[k, i] + R[i, k]) / s
    return q
