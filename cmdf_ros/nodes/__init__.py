"""cmdf_ros nodes."""
