"""
The end of a node process's ROS log file, which leaving by os._exit would cut short.

rcl writes the log file (under ROS_LOG_DIR) through rcl_logging_spdlog, which flushes it
every 5 s and at each ERROR line, and last when rcl's logging is finalised. The nodes leave
without that (nodes.common `_shutdown`: rclpy's logging teardown was seen to hang holding
the GIL) and then by os._exit, so the lines of the last 5 s never reached the file: every
log file of a run shorter than that was empty, and a longer one lost its end ('done after
step K'). `close_log_file` calls the logging library's own shutdown (it drops spdlog's
logger, which flushes and closes the file) through ctypes, in a thread and without the GIL,
so that a hang there costs `timeout` seconds, never the exit.
"""

import ctypes
import os
import threading

LIBRARY = 'librcl_logging_spdlog.so'
"""rcl's logging backend (rcl_logging_interface), as loaded by rcl."""

RCUTILS = 'librcutils.so'
"""Where the output handler of every log line is set (rcutils_logging_set_output_handler)."""


def close_log_file(timeout=1.0):
    """
    Flush and close this process's ROS log file; True if done within `timeout` s.

    Only right before the process ends. First every later line (another thread's) is sent to
    the console only: rcl's handler would still hand it to the backend, whose logger is then
    gone (a segfault, seen). A process without these libraries loaded (another logging
    backend) gets False, and its file is left as it is.
    """
    try:
        library = ctypes.CDLL(LIBRARY, mode=os.RTLD_NOLOAD)
        rcutils = ctypes.CDLL(RCUTILS, mode=os.RTLD_NOLOAD)
    except OSError:
        return False
    handler = rcutils.rcutils_logging_set_output_handler
    handler.argtypes, handler.restype = [ctypes.c_void_p], None
    handler(ctypes.cast(rcutils.rcutils_logging_console_output_handler, ctypes.c_void_p))
    worker = threading.Thread(target=library.rcl_logging_external_shutdown,
                              name='log-file-close', daemon=True)
    worker.start()
    worker.join(timeout)
    return not worker.is_alive()
