"""
The protocol of the cmdf_ros nodes as plain classes that never import rclpy.

The nodes only decode messages (cmdf_ros.codec), feed these classes and publish what they
hand back, so the whole protocol can be driven and tested without ROS: `consensus` (one
sensor's rounds), `deadline` (the auto round deadline), `localbus` (rounds between the
sensors of one process), `startup` (the start barrier), `joins` (which sensors reported which
step), `monitoring` (the monitor's indices, statistics and verdicts), `datacheck`
(consistency and identification), `timing` (time-triggered steps), `record` (the JSONL
record) and `bag`, `bagrecord` (rosbag2 MCAP).
"""
