"""Pinhole camera with OpenCV's lens distortion; intrinsics as the ROS camera_calibration files hold them."""

from dvstear.camera.model import CameraModel, StereoCamera

__all__ = ["CameraModel", "StereoCamera"]
