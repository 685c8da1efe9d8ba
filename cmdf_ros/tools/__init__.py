"""cmdf_ros tools."""
