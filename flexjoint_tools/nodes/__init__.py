"""rclpy nodes of the tools."""
