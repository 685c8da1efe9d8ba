"""
Work every node does at its start, done once in the fork server (preload.PRELOAD, last).

Imported only there: the forks inherit what it fills. rclpy's logger finds each call's
caller with inspect, whose first look-up resolves the file of every loaded module (about
0.2 CPU s with numpy and rclpy loaded: the first log line of every node paid it); after
this, a fork resolves only the modules it imported itself (rclpy's).
"""

import inspect

# A frame has no __module__: getmodule resolves it through the cache of every module's file.
inspect.getmodule(inspect.currentframe())
