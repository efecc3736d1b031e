"""rclpy nodes above the arm (controller, supervisor, replay): the only flexjoint_control modules,
with :mod:`flexjoint_common.ros.io`, that import ROS. They import nothing from flexjoint_sim:
the same nodes run unchanged against a hardware driver honouring CONTRACT.md.
"""
