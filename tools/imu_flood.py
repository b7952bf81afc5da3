"""
Another participant flooding a topic: serialised messages as fast as one process can publish.

For the trust tests and benchmarks (docs/RELIABILITY.md "Trust model"): a node of its own
process (the domain from ``ROS_DOMAIN_ID``) publishes one plausible sample — a 5° tilt on
``imu``, or +100 N·m on ``command`` — as pre-serialised bytes (no message object per publish),
for ``--seconds``, as fast as it can or at ``--rate`` Hz, then prints
``{"sent": n, "rate_hz": r}`` as JSON.  It waits for a subscriber first (``--wait``), so the
flood hits a running loop.

    python tools/imu_flood.py --topic imu --seconds 5
"""

from __future__ import annotations

import argparse
import json
import math
import time


def main(argv=None) -> int:
    """Run the flood; return the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--topic', choices=('imu', 'command'), default='imu')
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--rate', type=float, default=0.0, help='Hz; 0 = as fast as it can')
    ap.add_argument('--wait', type=float, default=20.0, help='s to wait for a subscriber')
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.serialization import serialize_message

    from flexbalance.imu.frames import encode, ImuMounting
    from flexbalance.model.parameters import PlantParameters
    from flexbalance.nodes.messages import fill_imu_message, set_torque

    rclpy.init()
    node = rclpy.create_node('flooder', start_parameter_services=False)
    if args.topic == 'imu':
        from sensor_msgs.msg import Imu

        plant = PlantParameters()
        msg = Imu()
        msg.header.frame_id = 'imu_link'
        fill_imu_message(msg, encode([math.radians(5.0), 0.0, 0.0], ImuMounting(
            length=plant.length, gravity=plant.gravity)))
        pub = node.create_publisher(Imu, 'imu', 10)
    else:
        from geometry_msgs.msg import WrenchStamped

        msg = WrenchStamped()
        set_torque(msg, 'frontal', 100.0)
        pub = node.create_publisher(WrenchStamped, 'command', 10)
    data = serialize_message(msg)
    deadline = time.monotonic() + args.wait
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    sent, start = 0, time.monotonic()
    end = start + args.seconds
    publish = pub.publish
    while True:
        for _ in range(100):
            publish(data)
        sent += 100
        now = time.monotonic()
        if now >= end:
            break
        if args.rate > 0:  # paced in bursts of 100: the next burst when it is due
            time.sleep(max(0.0, start + sent / args.rate - now))
    elapsed = time.monotonic() - start
    print(json.dumps({'sent': sent, 'rate_hz': sent / elapsed}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
