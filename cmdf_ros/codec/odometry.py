"""
Estimates as nav_msgs/msg/Odometry, for RViz, Nav2 and robot_localization.

The scenario's ``output`` (anything with ``frame_id``, ``child_frame_id``, ``position`` and
``velocity``) says which state entries are the position and the velocity: ``position`` and
``velocity`` are tuples of at most 3 zero-based state indices, for the x, y, z axes in that
order.
"""

import numpy as np
from nav_msgs.msg import Odometry

from .stamps import seconds_to_time
from .stamps import time_to_seconds

UNKNOWN_VARIANCE = 1e9
"""
The variance of every axis the state does not hold (std 31.6 km), with mean 0.

Odometry has no 'unknown' marker (sensor_msgs/Imu's -1 has no counterpart here), and its
consumers take the covariance as it is: robot_localization fuses what it is told, so a
huge variance is how an axis says 'no information' (fusing it changes next to nothing),
while 0 would claim a perfect value and a negative one makes the matrix indefinite, which
breaks the filters that invert it. 1e9 is far above any real variance of a robot, and the
unknown axes have zero covariance with the rest, so inverting the matrix does not mix the
large values into the known block.
"""

_AXES = ('x', 'y', 'z')


def _indices(output):
    position, velocity = tuple(output.position), tuple(output.velocity)
    if len(position) > 3 or len(velocity) > 3:
        raise ValueError(f'output.position and output.velocity hold at most 3 state indices, '
                         f'got {position} and {velocity}')
    return position, velocity


def _covariance(P, indices):
    """Return the 6x6 row-major covariance: P's block of `indices` first, the rest unknown."""
    out = np.zeros((6, 6))
    out[np.diag_indices(6)] = UNKNOWN_VARIANCE
    k = len(indices)
    if k:
        out[:k, :k] = P[np.ix_(indices, indices)]
    return out.ravel()


def odometry(stamp, x, P, output):
    """
    Return a sensor's estimate (x, P at `stamp`) as a nav_msgs/msg/Odometry.

    `stamp` is float seconds or, exactly, a (sec, nanosec) pair (core.timing's end_stamp).

    pose.pose.position holds x[output.position[0..2]], twist.twist.linear
    x[output.velocity[0..2]]; the orientation is the identity quaternion. pose.covariance
    and twist.covariance (6x6 row-major, in the order x, y, z, rot_x, rot_y, rot_z) hold
    the block of P of the position indices and of the velocity indices. The cross terms
    between position and velocity have no place in Odometry and are dropped. Every axis the
    state does not hold (a missing position or velocity axis, and every rotation) has mean 0,
    variance `UNKNOWN_VARIANCE` and zero covariance with everything else. The header's
    frame_id is ``output.frame_id``, child_frame_id ``output.child_frame_id`` ('' for None).
    """
    position, velocity = _indices(output)
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    msg = Odometry()
    msg.header.stamp = seconds_to_time(stamp)
    msg.header.frame_id = output.frame_id
    msg.child_frame_id = output.child_frame_id or ''
    pose, twist = msg.pose.pose, msg.twist.twist
    for axis, i in zip(_AXES, position):
        setattr(pose.position, axis, float(x[i]))
    for axis, i in zip(_AXES, velocity):
        setattr(twist.linear, axis, float(x[i]))
    # Odometry's default quaternion is already the identity; said here so it stays so.
    pose.orientation.w = 1.0
    msg.pose.covariance = _covariance(P, position)
    msg.twist.covariance = _covariance(P, velocity)
    return msg


def odometry_values(msg, output):
    """
    Return what an Odometry message holds of a state, for tests and tools.

    (stamp seconds, position values, velocity values, position block, velocity block): the
    values as arrays of len(output.position) and len(output.velocity), the blocks as square
    matrices of those sizes, read back from where `odometry` put them.
    """
    position, velocity = _indices(output)
    p, v = len(position), len(velocity)
    pose, twist = msg.pose.pose, msg.twist.twist
    return (time_to_seconds(msg.header.stamp),
            np.array([getattr(pose.position, a) for a in _AXES[:p]]),
            np.array([getattr(twist.linear, a) for a in _AXES[:v]]),
            np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)[:p, :p].copy(),
            np.asarray(msg.twist.covariance, dtype=np.float64).reshape(6, 6)[:v, :v].copy())
