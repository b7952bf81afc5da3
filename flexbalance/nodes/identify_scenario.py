"""
The metrics node's ``identify`` scenario: record the identification experiment (docs/IDENTIFY.md).

The controller adds the excitation (``excitation.enabled``); the metrics node drives nothing, it
records ``imu``, ``command`` and ``excitation`` for ``identify_window`` seconds from the first
IMU sample and reports whether the recording can be identified: no excitation heard, or a fall,
is an error with the reason; otherwise the command that identifies the bag.
"""

from __future__ import annotations

import math

from ..recording.analyze import FALL_ANGLE_RAD

#: (name, default, description, unit, minimum, maximum), as the node's other parameters
IDENTIFY_PARAMETER = (
    'identify_window', 61.5, "scenario 'identify': recording window from the first IMU sample "
    '(excitation start + duration + a tail)', 's', 1.0, 3600.0,
)


def identify_result(imu_rows, excitation_messages: int, bag_path, problems=()) -> dict:
    """
    Return the report of an ``identify`` recording.

    Parameters
    ----------
    imu_rows : sequence of (stamp_ns, φ_m, φ̇_m, a_m)
        The IMU samples of the window.
    excitation_messages : int
        Messages received on ``excitation``.
    bag_path : path-like or None
        The bag recorded (None: no bag, the recording cannot be identified).
    problems : sequence of str
        What went wrong with the run (the IMU stream stopped, ...): each makes it an error.

    """
    base = {'scenario': 'identify', 'samples': len(imu_rows),
            'excitation_messages': int(excitation_messages)}
    if problems or not imu_rows:
        return {'status': 'error', 'reason': '; '.join(problems) or 'no IMU samples', **base}
    fall = next((r for r in imu_rows if not math.isfinite(r[1]) or abs(r[1]) > FALL_ANGLE_RAD),
                None)
    if fall is not None:
        at = (fall[0] - imu_rows[0][0]) * 1e-9
        reason = (f'fall: |φ_m| passed {math.degrees(FALL_ANGLE_RAD):.0f}° at {at:.3f} s; '
                  'lower the excitation.rms_nm of the controller or use a more robust scheme')
        return {'status': 'error', 'reason': reason, **base}
    if not excitation_messages:
        reason = ("no excitation heard on 'excitation': start the controller with "
                  'excitation.enabled:=true')
        return {'status': 'error', 'reason': reason, **base}
    if bag_path is None:
        reason = "the identify scenario needs a bag: record_format 'mcap'"
        return {'status': 'error', 'reason': reason, **base}
    return {'status': 'ok', **base, 'bag': str(bag_path),
            'next': f'flexbalance identify {bag_path} --out <DIR>'}
