#!/usr/bin/env python3
"""
A stand-in for real sensor drivers, independent of cmdf_ros: plain rclpy and geometry_msgs.

    python test/timed_publisher.py --topics /r1/target,/r2/target --period 0.1 --log out.jsonl
        [--epoch 0] [--jitter 0.02] [--drop 2:4,3:7] [--early 1:5] [--odometry s1/odometry,...]
        [--clock OFFSET]

Every window (epoch + (k-1) period, epoch + k period] it publishes one
geometry_msgs/PointStamped per topic, stamped near the middle of the window (moved by up to
--jitter seconds, never out of it) and sent at that time; `--drop I:M` leaves out topic I (1-based)
when k % M == 0; `--early I:M` sends topic I an extra, earlier measurement in the window when
k % M == 0 (the later one must be the one used); `--nan I:M` sends topic I a later one with
NaN in it when k % M == 0 (it must be dropped). Each published measurement is a line of --log:
{"topic", "k", "sec", "nanosec", "y", "matched"} (matched: a reader was there); each
nav_msgs/Odometry received on an --odometry topic is a line {"odometry", "sec", "nanosec",
"position", "velocity", "pose_cov", "twist_cov"}.
With --clock it also publishes /clock (rosgraph_msgs/Clock, every 5 ms): simulated time
OFFSET + the wall time since it started, and stamps and windows follow that clock (for nodes
with use_sim_time). Runs until SIGINT/SIGTERM.
"""

import argparse
import json
import math
import random
import signal
import sys
import time

from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy


def _pairs(text):
    out = {}
    for part in filter(None, (text or '').split(',')):
        i, m = part.split(':')
        out[int(i)] = int(m)
    return out


def main():
    """Publish until stopped."""
    p = argparse.ArgumentParser()
    p.add_argument('--topics', required=True)
    p.add_argument('--period', type=float, required=True)
    p.add_argument('--epoch', type=float, default=0.0)
    p.add_argument('--jitter', type=float, default=0.02)
    p.add_argument('--drop', default='')
    p.add_argument('--early', default='')
    p.add_argument('--nan', default='')
    p.add_argument('--odometry', default='')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--log', required=True)
    p.add_argument('--clock', type=float, default=None)
    args = p.parse_args()
    topics = args.topics.split(',')
    drop, early, nan = _pairs(args.drop), _pairs(args.early), _pairs(args.nan)
    rng = random.Random(args.seed)
    T, t0 = args.period, args.epoch
    rclpy.init()
    node = rclpy.create_node('timed_publisher')
    log = open(args.log, 'w', encoding='utf-8')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(PointStamped, t, qos) for t in topics]
    wall0 = time.time()
    if args.clock is None:
        now = time.time
    else:
        from rosgraph_msgs.msg import Clock

        clock_pub = node.create_publisher(Clock, '/clock', 10)

        def now():
            return args.clock + time.time() - wall0

        def tick():
            msg = Clock()
            t = now()
            msg.clock.sec = math.floor(t)
            msg.clock.nanosec = min(int((t - msg.clock.sec) * 1e9), 999_999_999)
            clock_pub.publish(msg)
        node.create_timer(0.005, tick)

    def on_odometry(topic):
        def callback(msg):
            p, v = msg.pose.pose.position, msg.twist.twist.linear
            log.write(json.dumps({
                'odometry': topic, 'sec': msg.header.stamp.sec,
                'nanosec': msg.header.stamp.nanosec, 'frame_id': msg.header.frame_id,
                'position': [p.x, p.y, p.z], 'velocity': [v.x, v.y, v.z],
                'pose_cov': list(msg.pose.covariance),
                'twist_cov': list(msg.twist.covariance)}) + '\n')
        return callback

    for topic in filter(None, args.odometry.split(',')):
        node.create_subscription(Odometry, topic, on_odometry(topic), 10)

    def publish(i, k, stamp, bad=False):
        msg = PointStamped()
        sec = math.floor(stamp)
        msg.header.stamp.sec = sec
        msg.header.stamp.nanosec = min(int(round((stamp - sec) * 1e9)), 999_999_999)
        msg.header.frame_id = 'map'
        y = [rng.gauss(10.0 * i, 3.0), rng.gauss(-5.0, 3.0)]
        if bad:
            # Not logged: a message with NaN must never be used.
            msg.point.x, msg.point.y = float('nan'), y[1]
            pubs[i - 1].publish(msg)
            return
        msg.point.x, msg.point.y = y
        # A reader that has not matched yet (discovery) never gets this sample: say so.
        matched = pubs[i - 1].get_subscription_count() > 0
        pubs[i - 1].publish(msg)
        log.write(json.dumps({'topic': topics[i - 1], 'k': k, 'sec': msg.header.stamp.sec,
                              'nanosec': msg.header.stamp.nanosec, 'y': y,
                              'matched': matched}) + '\n')

    def step_stamps(k):
        half = 0.5 * T * 0.999
        return [t0 + (k - 0.5) * T + max(-half, min(half, rng.uniform(-1, 1) * args.jitter))
                for _ in topics]

    signal.signal(signal.SIGTERM, lambda *a: (_ for _ in ()).throw(KeyboardInterrupt()))
    k = math.floor((now() - t0) / T) + 2
    try:
        while rclpy.ok():
            stamps = step_stamps(k)
            due = min(stamps)
            while now() < due:
                rclpy.spin_once(node, timeout_sec=max(0.0, min(0.005, due - now())))
            for i in range(1, len(topics) + 1):
                if i in drop and k % drop[i] == 0:
                    continue
                if i in early and k % early[i] == 0:
                    publish(i, k, t0 + (k - 1) * T + 0.1 * T)
                publish(i, k, stamps[i - 1])
                if i in nan and k % nan[i] == 0:
                    # Stamped later in the window than the good one: it would win if used.
                    publish(i, k, stamps[i - 1] + 1e-3, bad=True)
            log.flush()
            k += 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        log.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
