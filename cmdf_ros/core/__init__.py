"""Filter mathematics, scenarios and topology: numpy, scipy and yaml only, never rclpy."""
