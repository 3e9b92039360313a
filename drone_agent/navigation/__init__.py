"""Pose estimation from MAVLink and landmark geolocation: pure code, no threads or I/O."""
