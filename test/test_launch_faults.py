"""
Tests of cmdf-launch's children and fault injection with stand-in processes (no ROS, no DDS).

The stand-ins are small Python processes named like the nodes: a 'plant' that says it holds
before a step, sensors that wait or SIGKILL themselves the way kill_at makes a sensor do.
"""

import os
import signal
import sys
import time

from cmdf_ros.tools.launch import Child, Faults, stop_all
import pytest

SLEEP = 'import time; time.sleep(60)'

# Says where it dies, as the sensor does for kill_at, then dies the same way; without kill_at
# in its arguments (a restart) it just waits.
SELF_KILL = ('import os, signal, sys, time\n'
             "if any('kill_at' in a for a in sys.argv):\n"
             "    sys.stderr.write('killing myself after round 1 of step 10 at 123.456\\n')\n"
             '    sys.stderr.flush()\n'
             '    os.kill(os.getpid(), signal.SIGKILL)\n'
             'time.sleep(60)\n')

HOLDING = ('import sys, time\n'
           "sys.stderr.write('plant: holding before step 4\\n')\n"
           'sys.stderr.flush()\n'
           'time.sleep(60)\n')


def python(code):
    """Return the argv of a Python stand-in running `code`."""
    return [sys.executable, '-c', code]


def wait_for(condition, timeout=20.0):
    """Wait until condition() is true; fail after `timeout` seconds."""
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            pytest.fail('condition not reached')
        time.sleep(0.05)


def poll_until(faults, children, env, run_dir, condition):
    """Poll `faults` as the launcher does until condition() holds."""
    def polled():
        faults.poll(children, env, run_dir)
        return condition()
    wait_for(polled)


@pytest.fixture
def children():
    """Collect the children of a test and stop them all at its end."""
    started = []
    yield started
    stop_all(started, grace_int=1.0, grace_term=1.0)


def test_child_fault_fields_are_declared(tmp_path, children):
    """A new Child is neither killed nor restarted; a restart says so from the start."""
    env = dict(os.environ)
    c = Child('sensor_1', python('pass'), env, str(tmp_path))
    r = Child('sensor_1.restart1', python('pass'), env, str(tmp_path), restarted=True)
    children += [c, r]
    assert (c.killed, c.restarted) == (False, False)
    assert (r.killed, r.restarted) == (False, True)
    wait_for(lambda: c.poll() == 0 and r.poll() == 0)
    assert os.path.isfile(tmp_path / 'sensor_1.stderr')


def test_child_tail_reads_stderr_and_stdout(tmp_path, children):
    """tail() gives the last non-blank lines of stderr, then of stdout."""
    code = "import sys; print('out 1'); print(); sys.stderr.write('err 1\\nerr 2\\n')"
    c = Child('plant', python(code), dict(os.environ), str(tmp_path))
    children.append(c)
    wait_for(lambda: c.poll() is not None)
    assert c.tail() == ['err 1', 'err 2', 'out 1']
    assert c.tail(1) == ['out 1']


def test_argv_of_the_plant_and_a_self_killing_sensor(tmp_path):
    """The plant gets hold_steps and hold_dir, a sensor killed mid-step its kill_at."""
    faults = Faults([(2, 8, None), (1, 3, None), (4, 5, 1)], None, str(tmp_path), print)
    assert faults.argv('plant', ['p']) == ['p', '-p', "hold_steps:='3,8'",
                                           '-p', f'hold_dir:={tmp_path}']
    assert faults.argv('sensor_4', ['s']) == ['s', '-p', "kill_at:='5:1'"]
    assert faults.argv('sensor_2', ['s']) == ['s']
    assert faults.argv('monitor', ['m']) == ['m']
    assert Faults([], None, str(tmp_path), print).argv('plant', ['p']) == ['p']


def test_kill_before_a_step_then_restart(tmp_path, children):
    """The plant holds before step 4: sensor 2 is killed, resume_4 appears, it restarts."""
    env = dict(os.environ)
    reports = []
    faults = Faults([(2, 4, None)], 0.0, str(tmp_path), reports.append)
    for name, code in (('plant', HOLDING), ('sensor_1', SLEEP), ('sensor_2', SLEEP)):
        children.append(Child(name, faults.argv(name, python(code)), env, str(tmp_path)))
    faults.attach(children)
    sensor_2 = children[2]
    poll_until(faults, children, env, str(tmp_path),
               lambda: faults.events.get(2) == ['killed@4', 'restarted'])
    assert sensor_2.killed and sensor_2.poll() == -signal.SIGKILL
    assert os.path.isfile(tmp_path / 'resume_4')
    assert reports[0].startswith(f'killed sensor 2 (SIGKILL, pid {sensor_2.proc.pid}) before '
                                 'step 4 at ')
    restart = children[-1]
    assert restart.name == 'sensor_2.restart1' and restart.restarted and not restart.killed
    assert restart.argv == sensor_2.argv
    assert reports[1] == f'restarted sensor 2 (pid {restart.proc.pid})'
    assert not children[1].killed


def test_kill_in_the_middle_of_a_step(tmp_path, children):
    """A sensor's own SIGKILL at kill_at is expected: reported, not a failure, restarted."""
    env = dict(os.environ)
    reports = []
    faults = Faults([(3, 10, 1)], 0.0, str(tmp_path), reports.append)
    sensor = Child('sensor_3', faults.argv('sensor_3', python(SELF_KILL)), env, str(tmp_path))
    other = Child('sensor_4', python(SELF_KILL + '\n# not planned'), env, str(tmp_path))
    children += [sensor, other]
    wait_for(lambda: sensor.poll() is not None)
    assert faults.expected_death(sensor)
    faults.poll(children, env, str(tmp_path))
    assert sensor.killed
    assert reports[0] == (f'killed sensor 3 (SIGKILL, pid {sensor.proc.pid}) after round 1 of '
                          'step 10 at 123.456')
    # --restart-after 0: the restart is due at once, in the same poll.
    assert faults.events == {3: ['killed@10:1', 'restarted']}
    restart = children[-1]
    assert restart.restarted and "kill_at:='10:1'" not in restart.argv
    assert restart.argv == sensor.argv[:-2]
    assert not faults.expected_death(restart) and not faults.expected_death(other)


def test_finished_waits_for_the_children_that_count(tmp_path, children):
    """Done when every child that is neither killed nor restarted exited with 0."""
    env = dict(os.environ)
    done = Child('plant', python('pass'), env, str(tmp_path))
    dead = Child('sensor_1', python(SLEEP), env, str(tmp_path))
    again = Child('sensor_1.restart1', python(SLEEP), env, str(tmp_path), restarted=True)
    children += [done, dead, again]
    wait_for(lambda: done.poll() is not None)
    assert not Faults.finished(children)
    dead.killed = True
    assert Faults.finished(children)
    stop_all(children, grace_int=1.0, grace_term=1.0)
    assert all(c.poll() is not None for c in children)


def test_port_files_and_mutexes_that_nobody_holds_are_removed(tmp_path, monkeypatch):
    """
    A port without lock files, or a port mutex, old enough and mapped by no process, goes.

    With its mutex (or port): a participant later given that port would open the broken
    one, or wait on the mutex a dead process holds, for ever. Kept: a port with a lock file
    (the tool's to judge), one just written, one a live process maps (here this one), and
    anything that is not a port.
    """
    import mmap
    import os
    import time

    from cmdf_ros.tools.launch import shm

    monkeypatch.setattr(shm, 'SHM_DIR', str(tmp_path))
    old = time.time() - 60
    files = {'fastrtps_port31675': b'', 'fastrtps_port31677': b'', 'fastrtps_port31677_el': b'',
             'fastrtps_port31679': b'x' * 64, 'sem.fastrtps_port31679_mutex': b'\0' * 32,
             'fastrtps_port31681': b'', 'sem.fastrtps_port31675_mutex': b'\0' * 32,
             'sem.fastrtps_port27411_mutex': b'\0' * 32, 'fastrtps_port31683': b'x' * 64,
             'fastrtps_0011223344556677': b'', 'sem.other': b'\0' * 32}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        if name != 'fastrtps_port31681':              # just created: may be on its way
            os.utime(tmp_path / name, (old, old))
    with open(tmp_path / 'fastrtps_port31683', 'r+b') as f, mmap.mmap(f.fileno(), 64):
        shm.remove_dead_ports()
    left = sorted(p.name for p in tmp_path.iterdir())
    gone = {'fastrtps_port31675', 'sem.fastrtps_port31675_mutex', 'fastrtps_port31679',
            'sem.fastrtps_port31679_mutex', 'sem.fastrtps_port27411_mutex'}
    assert left == sorted(set(files) - gone), left


def test_renice_reaches_every_thread_of_a_child(tmp_path):
    """Child.renice adds to each thread's niceness (Linux keeps one per thread)."""
    code = ('import threading, time\n'
            'for _ in range(3):\n'
            '    threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n'
            'print("up", flush=True)\n'
            'time.sleep(30)\n')
    child = Child('threads', [sys.executable, '-c', code], dict(os.environ), str(tmp_path))
    try:
        end = time.monotonic() + 20
        while time.monotonic() < end and 'up' not in open(child.out_path).read():
            time.sleep(0.02)
        task = f'/proc/{child.proc.pid}/task'

        def nices():
            return sorted(int(open(f'{task}/{t}/stat').read().rsplit(')', 1)[1].split()[16])
                          for t in os.listdir(task))
        base = os.getpriority(os.PRIO_PROCESS, 0)    # what the child inherited
        assert nices() == [base] * 4
        child.renice(7)
        assert nices() == [min(19, base + 7)] * 4
    finally:
        child.signal(signal.SIGKILL)
        child.proc.wait()


def test_only_sensors_whose_work_is_in_a_complete_record_may_be_stopped():
    """
    runner._finished_sensors: running sensor processes whose every sensor is in the last row.

    A sensor that hung before its last step is not in it and is never stopped as done; nor is
    anything before the record is complete, or a killed or restarted sensor.
    """
    import json
    from types import SimpleNamespace

    from cmdf_ros.tools.launch.runner import _finished_sensors

    def child(name, status=None, killed=False, restarted=False):
        return SimpleNamespace(name=name, poll=lambda: status, killed=killed,
                               restarted=restarted)

    last = json.dumps({'k': 10, 'estimates': {str(i): {} for i in (1, 2, 4, 5)}})
    kids = [child('plant', 0), child('monitor', 0), child('sensors_1-2'), child('sensor_3'),
            child('sensors_4-5'), child('sensor_6', 0), child('sensor_7', killed=True)]
    names = [c.name for c in _finished_sensors(kids, 10, 10, last)]
    assert names == ['sensors_1-2', 'sensors_4-5']          # sensor 3 never reported step 10
    assert _finished_sensors(kids, 9, 10, last) == []       # the record is not complete
    assert _finished_sensors(kids, 10, 0, last) == []       # an unbounded run never is
    assert _finished_sensors(kids, 10, 10, None) == []
    restarted = [child('sensor_1', restarted=True)]
    assert _finished_sensors(restarted, 10, 10, last) == []
