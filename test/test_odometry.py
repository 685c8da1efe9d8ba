"""Estimates as nav_msgs/msg/Odometry: every mean and covariance entry where it belongs."""

from types import SimpleNamespace

from cmdf_ros import codec
from nav_msgs.msg import Odometry
import numpy as np
import pytest

U = codec.UNKNOWN_VARIANCE


def _random(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    return rng.standard_normal(n), A @ A.T + np.eye(n)


def _output(position, velocity, child='base_link'):
    return SimpleNamespace(frame_id='odom', child_frame_id=child, position=position,
                           velocity=velocity)


def _expected(entries):
    """Return the 6x6 covariance with `entries` {(row, col): value}, unknown elsewhere."""
    out = np.diag([U] * 6)
    for (r, c), value in entries.items():
        out[r, c] = value
    return out


def _check(msg, x, means, pose_entries, twist_entries):
    pos, lin = msg.pose.pose.position, msg.twist.twist.linear
    assert [pos.x, pos.y, pos.z, lin.x, lin.y, lin.z] == means
    o, ang = msg.pose.pose.orientation, msg.twist.twist.angular
    assert [o.x, o.y, o.z, o.w, ang.x, ang.y, ang.z] == [0, 0, 0, 1, 0, 0, 0]
    assert np.array_equal(np.reshape(msg.pose.covariance, (6, 6)), _expected(pose_entries))
    assert np.array_equal(np.reshape(msg.twist.covariance, (6, 6)), _expected(twist_entries))


def test_planar_constant_velocity_state():
    """A state (px, vx, py, vy): 2-D position and velocity; z and every rotation unknown."""
    x, P = _random(4, 1)
    out = _output((0, 2), (1, 3), child=None)
    msg = codec.odometry(1797073999.25, x, P, out)
    assert isinstance(msg, Odometry)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1797073999, 250000000)
    assert msg.header.frame_id == 'odom' and msg.child_frame_id == ''
    _check(msg, x, [x[0], x[2], 0.0, x[1], x[3], 0.0],
           {(0, 0): P[0, 0], (0, 1): P[0, 2], (1, 0): P[2, 0], (1, 1): P[2, 2]},
           {(0, 0): P[1, 1], (0, 1): P[1, 3], (1, 0): P[3, 1], (1, 1): P[3, 3]})
    stamp, p, v, Pp, Pv = codec.odometry_values(msg, out)
    assert stamp == 1797073999.25
    assert p.tolist() == [x[0], x[2]] and v.tolist() == [x[1], x[3]]
    assert Pp.tolist() == [[P[0, 0], P[0, 2]], [P[2, 0], P[2, 2]]]
    assert Pv.tolist() == [[P[1, 1], P[1, 3]], [P[3, 1], P[3, 3]]]


def test_three_d_position_in_any_order_and_a_missing_velocity_axis():
    """With n = 6, position (4, 0, 2), velocity (5, 1), the blocks follow the axes."""
    x, P = _random(6, 2)
    out = _output((4, 0, 2), (5, 1))
    msg = codec.odometry(3.5, x, P, out)
    assert msg.child_frame_id == 'base_link'
    _check(msg, x, [x[4], x[0], x[2], x[5], x[1], 0.0],
           {(0, 0): P[4, 4], (0, 1): P[4, 0], (0, 2): P[4, 2],
            (1, 0): P[0, 4], (1, 1): P[0, 0], (1, 2): P[0, 2],
            (2, 0): P[2, 4], (2, 1): P[2, 0], (2, 2): P[2, 2]},
           {(0, 0): P[5, 5], (0, 1): P[5, 1], (1, 0): P[1, 5], (1, 1): P[1, 1]})
    stamp, p, v, Pp, Pv = codec.odometry_values(msg, out)
    assert stamp == 3.5 and p.tolist() == [x[4], x[0], x[2]] and v.tolist() == [x[5], x[1]]
    assert np.array_equal(Pp, P[np.ix_([4, 0, 2], [4, 0, 2])])
    assert np.array_equal(Pv, P[np.ix_([5, 1], [5, 1])])


def test_a_position_only_state_has_no_velocity_information():
    """No velocity leaves the whole twist unknown; the position-velocity cross terms go."""
    x, P = _random(3, 3)
    msg = codec.odometry(0.0, x, P, _output((0, 1, 2), ()))
    _check(msg, x, [x[0], x[1], x[2], 0.0, 0.0, 0.0],
           {(r, c): P[r, c] for r in range(3) for c in range(3)}, {})
    assert codec.odometry_values(msg, _output((0, 1, 2), ()))[2].size == 0


def test_unknown_variance_is_large_and_positive():
    """The consumers read it as 'no information': it must be positive and huge."""
    assert U >= 1e6 and U > 0
    with pytest.raises(ValueError, match='at most 3 state indices'):
        codec.odometry(0.0, np.zeros(4), np.eye(4), _output((0, 1, 2, 3), ()))
    with pytest.raises(ValueError, match='>= 0'):
        codec.odometry(-1.0, np.zeros(4), np.eye(4), _output((0,), ()))
