"""
Children forked from one process that has imported what they need (cmdf-launch --preload).

Every node process imports the same things before it can start its participant: the
interpreter, numpy, rclpy and the message packages, and this package; about 0.4 CPU s each,
so that on 2 cores the imports of a 12-process run take most of the time to its first step.
With --preload the standard library's fork server (multiprocessing, 'forkserver' context)
imports all of it but rclpy, rcl and DDS once (`PRELOAD`; the messages' type supports
too, see warm.py), and every child is a fork of that server: those imports are done, and
the pages they fill are shared until written. The server holds one thread and neither rcl,
nor Fast DDS, nor rcl's tracer; each fork loads rclpy and creates its own participant as a
fresh process does (OpenBLAS is given one thread, so that no BLAS
thread is forked either).

A program that runs cmdf-launch in its own process (cli.main, runner.run) needs the usual
``if __name__ == '__main__':`` guard: multiprocessing runs the main module of the program in
each fork (cmdf-launch's own entry points have it). cmdf-launch as a program starts the server
(`prestart`) before it imports the rest of itself, so that the two import at once; otherwise
the server starts with the first child.

A forked child behaves as an exec'd one for the launcher (`ForkedProcess` has the methods of
subprocess.Popen that `children.Child` uses) and for a user: its process title is its
command line (setproctitle), so ``pgrep -f __node:=sensor_3`` and ``kill -9`` from another
terminal find it; its stdout and stderr are files of the run folder; it has its own process
group and dies with the server, which dies with the launcher. Its parent is the server,
which collects its exit status for the launcher.
"""

import contextlib
import importlib
import multiprocessing
import os
import signal
import sys

PRELOAD = ('numpy', 'yaml', 'std_msgs.msg', 'diagnostic_msgs.msg',
           'cmdf_ros.codec', 'cmdf_ros.codec.auth', 'cmdf_ros.codec.inputs',
           'cmdf_ros.core.cmdf', 'cmdf_ros.core.indices', 'cmdf_ros.core.scenario',
           'cmdf_ros.core.simulate', 'cmdf_ros.core.steady', 'cmdf_ros.protocol.consensus',
           'cmdf_ros.protocol.joins',
           'cmdf_ros.protocol.localbus', 'cmdf_ros.protocol.monitoring',
           'cmdf_ros.protocol.record', 'cmdf_ros.protocol.startup', 'cmdf_ros.protocol.timing',
           'cmdf_ros.tools.launch', 'cmdf_ros.tools.launch.children',
           __name__, 'cmdf_ros.tools.launch.warm')
"""
What the server imports: everything the nodes import except rclpy, rcl and DDS (numpy,
PyYAML, the message classes, this package's core, codec and protocol; not scipy.special,
which only the monitor needs: in the server, every fork would map it);
the launcher's package, which multiprocessing runs as the fork's main module when
cmdf-launch is a console script (its ``__main__`` guard keeps it from running); this module
(whose `_child_main` each fork runs) and, last, `warm`.

Not rclpy: loading the ROS libraries starts threads (rcl's LTTng-UST tracer starts two), and
a fork copies a locked mutex of a thread it does not copy. Seen: a fork of a server that had
imported rclpy hung in rclpy's Node() about once in twenty, and with LTTng-UST's fork hooks
still once in a few hundred under load. Each fork imports rclpy itself (about 0.1 CPU s);
a test checks that the server has one thread and none of rcl, the rmw implementation, Fast
DDS and LTTng-UST loaded.
"""

_SERVER_ENV = {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1'}
"""Set for the server (when not set): no BLAS threads exist in it when it forks."""

_SERVER_IGNORES = (signal.SIGTERM, signal.SIGHUP)
"""
Ignored by the server (it inherits them ignored, and a fork sets them back to default).

The server is in the launcher's process group: a SIGTERM or SIGHUP to the group (timeout(1),
a closed terminal) would end it, and every fork at once with it, before the launcher could
stop the nodes in order (SIGINT first) and read how each ended.
"""


class PreloadError(RuntimeError):
    """The fork server cannot be used (it names why)."""


def _child_main(module, args, title, env, out_path, err_path, nice):
    """Run in the forked child: become the process `title` of `env`, then run `module`."""
    from .children import _child_setup
    _release_server()
    for signum in _SERVER_IGNORES:
        signal.signal(signum, signal.SIG_DFL)
    _child_setup(nice)
    for fd, path in ((1, out_path), (2, err_path)):
        target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(target, fd)
        os.close(target)
    # As under PYTHONUNBUFFERED, which the exec'd children get: every line reaches the file.
    sys.stdout = open(1, 'w', buffering=1, closefd=False)
    sys.stderr = open(2, 'w', buffering=1, closefd=False)
    # The title first: setproctitle finds the argv memory it rewrites from the C environ
    # array, which changing the environment moves.
    import setproctitle
    setproctitle.setproctitle(title)
    os.environ.clear()
    os.environ.update(env)
    mod = importlib.import_module(module)
    sys.argv = [getattr(mod, '__file__', module)] + list(args)
    raise SystemExit(mod.main())


def _release_server():
    """
    Close this fork's copy of the fork server's keep-alive pipe.

    The server runs until every holder of that pipe's write end is gone, and multiprocessing
    hands one to each fork: a fork left running would keep the server alive after the
    launcher died, and with it itself (it dies with its parent, the server, by
    PR_SET_PDEATHSIG). Without its copy the server ends with the launcher, and the forks
    with the server, as exec'd children end with the launcher.
    """
    from multiprocessing import forkserver
    server = getattr(forkserver, '_forkserver', None)
    fd = getattr(server, '_forkserver_alive_fd', None)
    if fd is not None:
        os.close(fd)
        server._forkserver_alive_fd = None


class ForkedProcess:
    """A child forked by the server: the part of subprocess.Popen's interface used here."""

    def __init__(self, process):
        """Wrap a started multiprocessing.Process."""
        self._process = process
        self.pid = process.pid
        self.returncode = None

    def poll(self):
        """Return the exit status (negative: the signal), or None while it runs."""
        if self.returncode is None:
            self.returncode = self._process.exitcode
        return self.returncode

    def send_signal(self, signum):
        """Send `signum` to the child."""
        os.kill(self.pid, signum)

    def kill(self):
        """SIGKILL the child."""
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout=None):
        """Wait for the child to exit; return its status (None if `timeout` passed first)."""
        self._process.join(timeout)
        return self.poll()


def prestart(argv):
    """
    Start the fork server now, unless `argv` (cmdf-launch's options) asks for none; True if so.

    cmdf-launch as a program calls this before it imports the rest of itself: the server's
    imports (0.3-0.7 s on a core) then overlap the launcher's own and its validation of the
    scenario, instead of following them. Preloader finds it running; without setproctitle
    nothing starts here (Preloader says what is missing). `stop_server` ends it.
    """
    # argparse takes any unambiguous prefix of an option: --no-p is --no-preload.
    if '-h' in argv or any(len(a) >= n and option.startswith(a) for a in argv
                           for option, n in (('--no-preload', 6), ('--help', 3))):
        return False
    try:
        Preloader(PRELOAD)          # checks setproctitle, sets the server's preload
    except PreloadError:
        return False
    from multiprocessing import forkserver

    with _server_start():
        forkserver.ensure_running()
    return True


def stop_server():
    """
    End the fork server at once (after the children, or when cmdf-launch started none).

    It would end when this process does, but only between two requests: one still importing
    `PRELOAD` (an error exit right after `prestart`) held the launcher's stdout and stderr,
    which it inherited, open for up to 0.7 s more. It ignores SIGTERM (see _SERVER_IGNORES).
    """
    from multiprocessing import forkserver

    server = forkserver._forkserver     # the module's one server; no public way to stop it
    pid = getattr(server, '_forkserver_pid', None)
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    server._stop()


class Preloader:
    """Start children as forks of one fork server that has imported `PRELOAD`."""

    def __init__(self, modules=PRELOAD):
        """Prepare the server (it starts with the first child, unless `prestart` ran)."""
        try:
            import setproctitle  # noqa: F401 - checked here, used in the children
        except ImportError as exc:
            raise PreloadError(f'--preload needs the setproctitle package ({exc})') from None
        self._context = multiprocessing.get_context('forkserver')
        self._context.set_forkserver_preload(list(modules))

    def start(self, argv, env, out_path, err_path, nice=0):
        """
        Start `argv` (``[python, '-m', module, *args]``) as a fork; return a ForkedProcess.

        The child gets the environment `env`, stdout and stderr appended to the two paths,
        and `nice`, as children.Child gives an exec'd one.
        """
        if len(argv) < 3 or argv[1] != '-m':
            raise PreloadError(f'--preload runs python -m MODULE children only, not {argv}')
        title = ' '.join(argv)
        process = self._context.Process(
            target=_child_main, name=title[:64], daemon=True,
            args=(argv[2], argv[3:], title, dict(env), out_path, err_path, nice))
        with _server_start():
            process.start()
        return ForkedProcess(process)


@contextlib.contextmanager
def _server_start():
    """
    While a child starts (the first starts the server): the server's environment, signals.

    What the server inherits from this process then: `_SERVER_ENV` where unset and
    `_SERVER_IGNORES` ignored; this process gets both back as they were.
    """
    env = {key: os.environ.get(key) for key in _SERVER_ENV}
    handlers = {signum: signal.signal(signum, signal.SIG_IGN) for signum in _SERVER_IGNORES}
    for key, value in _SERVER_ENV.items():
        os.environ.setdefault(key, value)
    try:
        yield
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        for key, value in env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
