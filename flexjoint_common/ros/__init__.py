"""rclpy helpers of both sides: message conversions, parameters, signals, environment."""
