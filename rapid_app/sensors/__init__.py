"""Sensors: the depth camera pipeline (stereo + SGM or analytic) and the IMU."""
