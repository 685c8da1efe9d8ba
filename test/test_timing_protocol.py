"""Time-triggered steps without ROS: measurement windows, the start agreement, exact stamps."""

from fractions import Fraction

from cmdf_ros import codec
from cmdf_ros.core.timing import Timing
from cmdf_ros.protocol.timing import MeasurementWindows
from cmdf_ros.protocol.timing import StartAgreement
import pytest

T = Timing(0.1, 1000.0)


def test_the_latest_measurement_of_a_window_is_kept():
    """Later stamps replace earlier ones of the same window; an older one is superseded."""
    w = MeasurementWindows(T)
    # Step 3 is (1000.2, 1000.3]: its end belongs to it, its start does not.
    assert T.step_of((1000, 300_000_000)) == 3 and T.step_of((1000, 200_000_000)) == 2
    assert w.add((1000, 250_000_000), 'a') == 'ok'
    assert w.add((1000, 300_000_000), 'b') == 'superseded'        # a is replaced by b
    assert w.add((1000, 260_000_000), 'c') == 'superseded'        # c is older than b
    assert w.add((1000, 350_000_000), 'd') == 'ok'                # step 4
    got = w.take(3)
    assert got.y == 'b' and got.exact == Fraction(10003, 10)
    assert w.add((1000, 299_000_000), 'late') == 'late'           # step 3 has started
    assert w.take(4).y == 'd' and w.take(5) is None
    assert w.add((1000 + 10 ** 4, 0), 'far') == 'early'


def test_skipping_to_the_first_step_forgets_what_came_before():
    """Measurements of windows before the network's first step are dropped."""
    w = MeasurementWindows(T)
    w.add((1000, 150_000_000), 'old')
    w.add((1000, 450_000_000), 'new')
    w.skip_to(5)
    assert w.add((1000, 350_000_000), 'before the start') == 'stale'
    assert w.take(2) is None and w.take(5).y == 'new'


def test_float_stamps_cannot_be_exact_at_unix_times():
    """Why stamps travel as (sec, nanosec): a float at 1.8e9 s is 240 ns coarse."""
    t = Timing(0.1)
    k = 17_973_676_356
    sec, nanosec = t.end_stamp(k)
    assert (sec, nanosec) == (1_797_367_635, 600_000_000)
    assert t.step_of((sec, nanosec)) == k
    assert t.step_of((sec, nanosec + 1)) == k + 1
    # The nearest float to the window's end is off by about 95 ns: not a stamp to compare.
    assert abs(Fraction(t.end(k)) - t.exact_end(k)) > Fraction(1, 10 ** 9)
    stamp = codec.seconds_to_time((sec, nanosec))
    assert (stamp.sec, stamp.nanosec) == (sec, nanosec)
    with pytest.raises(ValueError, match='nanosec'):
        codec.seconds_to_time((sec, 10 ** 9))


def test_every_sensor_agrees_on_the_largest_ready_step():
    """The start is the largest ready step, whatever order the flags come in."""
    flags = [(1, 40), (2, 42), (3, 41)]
    for order in ([0, 1, 2], [2, 1, 0], [1, 2, 0]):
        for own, own_ready in flags:
            a = StartAgreement([1, 2, 3])
            a.add(own, own_ready)
            assert a.decide(own_ready) is None and len(a.missing()) == 2
            for n in order:
                sender, ready = flags[n]
                a.add(sender, ready)
            assert a.decide(own_ready) == ('start', 42, 42)


def test_the_monitor_is_waited_for_and_a_restarted_sensor_joins():
    """With monitor=True the monitor's flag is needed; a late sensor sees a running network."""
    a = StartAgreement([1, 2], monitor=True)
    a.add(1, 10)
    a.add(2, 11)
    assert a.decide(10) is None and a.missing() == [0]
    a.add(0, 12)
    assert a.decide(10) == ('start', 12, 12)
    # Sensor 2 restarted much later: the others' flags say the network started at 12.
    b = StartAgreement([1, 2])
    b.add(1, 10, started=12)
    b.add(2, 95)
    assert b.decide(95) == ('join', 95, 12) and b.network_start() == 12
    # A flag that has started at a step not before this sensor's own: a normal start.
    c = StartAgreement([1, 2])
    c.add(1, 12, started=12)
    c.add(2, 12)
    assert c.decide(12) == ('start', 12, 12)
