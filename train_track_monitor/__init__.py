"""train_track_monitor: rail roughness from axle-box accelerations.

A numpy/scipy core (vehicle model, state space, modal reduction, FOH
discretisation, simulator, dual Kalman filter) with a thin ROS 2 shell in
``train_track_monitor.nodes``. Nothing outside ``nodes/`` imports rclpy.
"""
__version__ = "0.1.0"
