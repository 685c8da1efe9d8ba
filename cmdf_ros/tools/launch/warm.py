"""
Work every node does at its start, done once in the fork server (preload.PRELOAD, last).

Imported only there: the forks inherit what it does.

- rclpy's logger finds each call's caller with inspect, whose first look-up resolves the
  file of every loaded module (about 0.2 CPU s with numpy and rclpy loaded: the first log
  line of every node paid it); after this, a fork resolves only the modules it imported
  itself (rclpy's).
- Every node's first publisher or subscription loads the C type support of its message
  package, and its Node the type support of rcl_interfaces (/rosout, /parameter_events):
  0.12 CPU s a node with rosidl_generator_py, which loads them (cProfile). These are the
  generated message libraries, the rosidl runtime, rcutils and rmw's interface library: no
  thread, no DDS, no tracer (rcl, Fast DDS and LTTng-UST come with rclpy, in each fork; a
  test checks what the server has loaded).
"""

import inspect

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Log
from rcl_interfaces.msg import ParameterEvent
from std_msgs.msg import Float64MultiArray

for _message in (Float64MultiArray, DiagnosticArray, Log, ParameterEvent):
    # What rclpy's check_for_type_support calls; idempotent, so a fork finds it done.
    type(_message).__import_type_support__()

# A frame has no __module__: getmodule resolves it through the cache of every module's file.
inspect.getmodule(inspect.currentframe())
