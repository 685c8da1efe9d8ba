"""
The protocol of the cmdf_ros nodes as plain classes that never import rclpy.

The nodes only decode messages (cmdf_ros.codec), feed these classes and publish what they
hand back, so the whole protocol can be driven and tested without ROS: `consensus` (one
sensor's rounds), `startup` (the start barrier), `joins` (which sensors reported which step),
`monitoring` (the monitor's indices, statistics and verdicts) and `record` (the JSONL record).
"""
