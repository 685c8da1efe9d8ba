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


def close_log_file(timeout=1.0):
    """
    Flush and close this process's ROS log file; True if done within `timeout` s.

    Only right before the process ends: rcl still thinks its logger is there, and a log
    line after this would go to a logger that is gone. A process without the library
    loaded (another logging backend) gets False, and its file is left as it is.
    """
    try:
        library = ctypes.CDLL(LIBRARY, mode=os.RTLD_NOLOAD)
    except OSError:
        return False
    worker = threading.Thread(target=library.rcl_logging_external_shutdown,
                              name='log-file-close', daemon=True)
    worker.start()
    worker.join(timeout)
    return not worker.is_alive()
