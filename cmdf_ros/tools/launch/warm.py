"""
Work every node does at its start, done once in the fork server (preload.PRELOAD, last).

Imported only there: the forks inherit what it fills.

- rclpy loads a message type's C type support at the first endpoint of that type (about
  5 ms each, and rosidl_generator_py with the first);
- rclpy's logger finds each call's caller with inspect, whose first look-up resolves the
  file of every loaded module (about 0.2 CPU s with numpy and rclpy loaded: the first log
  line of every node paid it).

And one thing a fork needs: rcl's tracing library (LTTng-UST, in the ROS wheels) starts two
listener threads when it is loaded, and a fork taken while one of them holds a lock of its
leaves the child stuck at its first tracepoint (seen: a sensor hung in rclpy's Node() about
once in twenty forks). LTTng-UST's own fork hooks (what its liblttng-ust-fork.so wrapper
calls around fork) are registered with os.register_at_fork, so every fork is taken with
those locks held by the forking thread and the child restarts the listeners.
"""

import ctypes
import inspect
import os

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Log
from rcl_interfaces.msg import ParameterEvent
import rclpy.type_support
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import String

for _type in (DiagnosticArray, Float64MultiArray, Log, ParameterEvent, String):
    rclpy.type_support.check_for_type_support(_type)

# A frame has no __module__: getmodule resolves it through the cache of every module's file.
inspect.getmodule(inspect.currentframe())


def _lttng_ust():
    """Return the LTTng-UST library this process has loaded (ctypes), or None."""
    with open('/proc/self/maps') as f:
        paths = {line.split()[-1] for line in f if 'liblttng-ust' in line}
    for path in sorted(paths):
        name = os.path.basename(path)
        if name.startswith('liblttng-ust-') and 'tracepoint' not in name:
            lib = ctypes.CDLL(path)
            if all(hasattr(lib, f) for f in ('ust_before_fork', 'ust_after_fork_parent',
                                             'ust_after_fork_child')):
                return lib
    return None


_UST = _lttng_ust()
_SIGSET = ctypes.create_string_buffer(128)      # a sigset_t, from before a fork to after it
if _UST is not None:
    os.register_at_fork(before=lambda: _UST.ust_before_fork(_SIGSET),
                        after_in_parent=lambda: _UST.ust_after_fork_parent(_SIGSET),
                        after_in_child=lambda: _UST.ust_after_fork_child(_SIGSET))
