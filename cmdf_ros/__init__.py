"""ROS 2 nodes and tools for consensus-based distributed filtering (CMDF)."""
