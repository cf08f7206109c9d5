"""Stereolabs ZED2 over UVC: discovery, capture, calibration, rectification, stereo sources."""
