"""cmdf-launch's preload server (tools/launch/preload.py), without DDS: forks and their state."""

import os
import signal
import sys
import time

from cmdf_ros.tools.launch import preload
import pytest


@pytest.fixture(autouse=True)
def own_server():
    """Stop the fork server after each test: it is one per process, with its first preload."""
    yield
    from multiprocessing import forkserver
    forkserver._forkserver._stop()       # the method CPython's own tests stop it with


def test_without_setproctitle_the_preload_says_what_is_missing(monkeypatch):
    """No setproctitle: PreloadError naming it (the runner then execs every node)."""
    monkeypatch.setitem(sys.modules, 'setproctitle', None)
    with pytest.raises(preload.PreloadError, match='setproctitle'):
        preload.Preloader()


def test_only_python_dash_m_children_can_be_forked():
    """A command that is not `python -m MODULE ...` is refused by name, not run."""
    with pytest.raises(preload.PreloadError, match='python -m MODULE'):
        preload.Preloader(modules=()).start(['/bin/true'], dict(os.environ), os.devnull,
                                            os.devnull)


def test_a_fork_has_its_title_environment_files_status_and_group(tmp_path):
    """
    A fork has its command line as title, the environment given and its own process group.

    Its stdout and stderr are in the files given; its status is what its main returned, or
    minus the signal that killed it.
    """
    mod = tmp_path / 'probe_main.py'
    mod.write_text(
        'import os, sys, time\n'
        'def main():\n'
        '    print("argv", sys.argv[1:], os.environ.get("PROBE"), flush=True)\n'
        '    print("pgid", os.getpgid(0) == os.getpid(), file=sys.stderr)\n'
        '    time.sleep(float(sys.argv[1]))\n'
        '    return 7\n')
    sys.path.insert(0, str(tmp_path))
    try:
        server = preload.Preloader(modules=('probe_main',))
        env = dict(os.environ, PROBE='here')
        out, err = tmp_path / 'out', tmp_path / 'err'
        quick = server.start([sys.executable, '-m', 'probe_main', '0.5', '__node:=probe_1'],
                             env, str(out), str(err))
        slow = server.start([sys.executable, '-m', 'probe_main', '60'], env, os.devnull,
                            os.devnull)
        want = f'{sys.executable} -m probe_main 0.5 __node:=probe_1'.encode()
        deadline, title = time.monotonic() + 20, b''
        while title != want and time.monotonic() < deadline:
            # The fork imports this package's launcher first (not preloaded here).
            with open(f'/proc/{quick.pid}/cmdline', 'rb') as f:
                title = f.read().rstrip(b'\0')
            time.sleep(0.02)
        assert title == want
        assert quick.wait(30) == 7
        assert out.read_text() == "argv ['0.5', '__node:=probe_1'] here\n"
        assert err.read_text() == 'pgid True\n'
        slow.kill()
        assert slow.wait(30) == -9
    finally:
        sys.path.remove(str(tmp_path))


def test_the_server_forks_with_one_thread_and_no_rcl_dds_or_tracer(tmp_path):
    """
    The real preload: a fork finds numpy and this package loaded, rclpy not, and its parent.

    Its parent (the server) has one thread and has loaded neither rcl, nor the rmw
    implementation, nor Fast DDS, nor rcl's tracer: a fork copies no thread, so no mutex a
    missing thread holds (a server with rclpy loaded had LTTng-UST's two threads, and a fork
    hung in Node()). The message type supports it loads (warm.py) are plain libraries.
    """
    mod = tmp_path / 'probe_server.py'
    mod.write_text(
        'import os, sys\n'
        'def main():\n'
        '    parent = os.getppid()\n'
        '    libs = {line.split()[-1].rsplit("/", 1)[-1].split(".so")[0]\n'
        '            for line in open(f"/proc/{parent}/maps") if ".so" in line}\n'
        '    banned = ("librcl", "librmw_fastrtps_cpp", "librmw_fastrtps_shared_cpp",\n'
        '              "libfastrtps", "libtracetools")\n'
        '    print(len(os.listdir(f"/proc/{parent}/task")),\n'
        '          sorted(lib for lib in libs if lib in banned or "lttng" in lib),\n'
        '          "libstd_msgs__rosidl_typesupport_c" in libs,\n'
        '          "numpy" in sys.modules, "cmdf_ros.protocol.consensus" in sys.modules,\n'
        '          "rclpy" in sys.modules, "scipy" in sys.modules)\n'
        '    return 0\n')
    sys.path.insert(0, str(tmp_path))
    try:
        server = preload.Preloader(modules=preload.PRELOAD + ('probe_server',))
        out = tmp_path / 'out'
        child = server.start([sys.executable, '-m', 'probe_server'], dict(os.environ),
                             str(out), os.devnull)
        assert child.wait(60) == 0
    finally:
        sys.path.remove(str(tmp_path))
    # Nor scipy, which only the monitor imports: every fork would map it.
    assert out.read_text() == '1 [] True True True False False\n'


def test_the_server_outlives_a_group_signal_and_leaves_the_launcher_as_it_was(tmp_path):
    """
    SIGTERM to the server (as a signal to the launcher's group): it and its forks run on.

    A fork takes SIGTERM as usual; the launcher's environment and handlers are unchanged.
    """
    mod = tmp_path / 'probe_wait.py'
    mod.write_text('import time\ndef main():\n    time.sleep(60)\n    return 0\n')
    sys.path.insert(0, str(tmp_path))
    env_before = {k: os.environ.get(k) for k in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')}
    handler = signal.getsignal(signal.SIGTERM)
    try:
        server = preload.Preloader(modules=('probe_wait',))
        child = server.start([sys.executable, '-m', 'probe_wait'], dict(os.environ),
                             os.devnull, os.devnull)
        assert {k: os.environ.get(k) for k in env_before} == env_before
        assert signal.getsignal(signal.SIGTERM) is handler
        parent = None
        deadline = time.monotonic() + 20
        while parent in (None, os.getpid()) and time.monotonic() < deadline:
            with open(f'/proc/{child.pid}/stat') as f:
                parent = int(f.read().rsplit(')', 1)[1].split()[1])
        os.kill(parent, signal.SIGTERM)
        time.sleep(0.5)
        assert child.poll() is None
        os.kill(parent, 0)                       # the server is still there
        child.send_signal(signal.SIGTERM)
        assert child.wait(30) == -signal.SIGTERM
    finally:
        sys.path.remove(str(tmp_path))


@pytest.mark.parametrize('argv', [['x.yaml', '--no-preload'], ['x.yaml', '--no-pre'], ['-h'],
                                  ['--he'], ['x.yaml', '--help']])
def test_prestart_starts_no_server_when_the_options_ask_for_none(argv):
    """--no-preload and --help, also as the prefixes argparse takes, start nothing."""
    from multiprocessing import forkserver
    assert preload.prestart(argv) is False
    assert forkserver._forkserver._forkserver_pid is None


def test_stop_server_ends_a_server_that_is_still_importing(tmp_path):
    """Stop_server after prestart: the server is gone (killed, reaped), not left importing."""
    from multiprocessing import forkserver
    mod = tmp_path / 'probe_slow.py'
    mod.write_text('import time\ntime.sleep(30)\n')
    sys.path.insert(0, str(tmp_path))
    try:
        preload.PRELOAD, saved = ('probe_slow',), preload.PRELOAD
        assert preload.prestart(['x.yaml'])
        pid = forkserver._forkserver._forkserver_pid
        os.kill(pid, 0)                          # running (importing for 30 s)
        preload.stop_server()
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
        assert forkserver._forkserver._forkserver_pid is None
        preload.stop_server()                    # none running: nothing to do
    finally:
        preload.PRELOAD = saved
        sys.path.remove(str(tmp_path))


def test_a_launcher_that_fails_early_leaves_no_server(tmp_path):
    """
    cmdf-launch with a missing scenario: exit 2, and its early-started server is gone too.

    Seen: the server, still importing, kept the launcher's stdout and stderr open after the
    launcher had exited, so `$(cmdf-launch ...)` waited for it.
    """
    import subprocess
    marker = f'CMDF_TEST_MARK_{os.getpid()}'
    env = dict(os.environ, CMDF_TEST_MARK=marker)
    with open(tmp_path / 'out', 'w') as out:
        res = subprocess.run([sys.executable, '-m', 'cmdf_ros.tools.launch',
                              str(tmp_path / 'missing.yaml')], env=env, stdout=out,
                             stderr=out, timeout=60)
    assert res.returncode == 2
    left = []
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{pid}/environ', 'rb') as f, open(f'/proc/{pid}/cmdline') as g:
                # Not multiprocessing's resource tracker: it imports nothing and ends on its own
                # as soon as it sees the launcher's end of its pipe close.
                if marker.encode() in f.read() and 'forkserver' in g.read():
                    left.append(pid)
        except OSError:
            pass
    assert left == []
