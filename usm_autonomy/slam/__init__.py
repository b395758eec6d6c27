"""Stereo-visual-inertial odometry: evaluation tools, IMU preintegration, front end, odometry."""
