"""
The QoS profiles of every topic the nodes publish or take, stated once.

All keep-last.  The 1 kHz stream is best effort where a late sample is worthless (the
controller's ``imu``) and reliable where every sample counts (commands, ``imu_ideal`` for the
measures); schedules (references, disturbances) are deep and reliable, and the metrics node's
scenario is also transient-local so a late-joining reader still gets it.

A bag records the profiles its topics' publishers offer (:func:`offered_qos_profiles`), as
``ros2 bag record`` does.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _profile(depth, reliability, **more):
    return QoSProfile(
        depth=depth, reliability=reliability, history=HistoryPolicy.KEEP_LAST, **more
    )


_BEST_EFFORT, _RELIABLE = ReliabilityPolicy.BEST_EFFORT, ReliabilityPolicy.RELIABLE
# the controller's IMU subscription: a sample late is worth nothing
SENSOR = _profile(10, _BEST_EFFORT)
# the inputs taken with their writer (source_take): every writer shares a keep-last history, so
# it is deep enough that a flood by another writer (tens of kHz) does not push the trusted
# writer's samples out while the node is descheduled for a few ms
TRUSTED_SENSOR = _profile(1000, _BEST_EFFORT)
TRUSTED_COMMANDS = _profile(1000, _RELIABLE)
# commands, the plant's imu and /clock
RELIABLE = _profile(10, _RELIABLE)
# commands and imu_ideal taken by the plant and the metrics node: a reader stalled for up to
# 0.1 s at 1 kHz loses none
BUFFERED = _profile(100, _RELIABLE)
# reference and disturbance schedules
SCHEDULE = _profile(1000, _RELIABLE)
# the metrics node's recording of imu and command: as received, never holding up the loop
RECORD = _profile(1000, _BEST_EFFORT)
# imu_ideal recorded for the measures (published only by the plant, reliably)
IDEAL = _profile(1000, _RELIABLE)
# the scenario's publishers: reliable and transient-local, which every reliable subscriber
# accepts (volatile ones too), so a late-joining transient-local reader still gets it
SCENARIO = _profile(100, _RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _duration(d):
    seconds, nanoseconds = divmod(d.nanoseconds, 10**9)  # infinite: rmw's {9223372036, 854775807}
    return {'sec': seconds, 'nsec': nanoseconds}


def offered_qos_profiles(node, topic):
    """Return the profiles the publishers of ``topic`` offer, in rosbag2's metadata form."""
    return [
        {
            'history': q.history.name.lower(),
            'depth': q.depth,
            'reliability': q.reliability.name.lower(),
            'durability': q.durability.name.lower(),
            'deadline': _duration(q.deadline),
            'lifespan': _duration(q.lifespan),
            'liveliness': q.liveliness.name.lower(),
            'liveliness_lease_duration': _duration(q.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': q.avoid_ros_namespace_conventions,
        }
        for q in (info.qos_profile for info in node.get_publishers_info_by_topic(topic))
    ]
