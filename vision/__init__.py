"""The marker-pose camera of the thesis's experimental loop: scene, ceiling camera, marker pose and
velocity estimation. See vision/README.md for conventions and measured
accuracy."""

from vision.camera_loop import MarkerCameraHandles, add_marker_camera
from vision.estimator import (
    DetectionFaults,
    MarkerPoseEstimator,
    ippe_pose_from_corners,
    planar_pose_from_corners,
)
from vision.imaging import (
    CameraCalibration,
    ImagingConfig,
    ImagingModel,
    calibrate_camera,
)
from vision.marker import MarkerConfig, marker_image, write_marker_texture
from vision.scene import (
    CameraConfig,
    MarkerScene,
    PlanarPoseToGeometryPose,
    add_marker_scene,
)
from vision.velocity_filter import PoseVelocityEstimator, VelocityFilterConfig

__all__ = [
    "CameraCalibration",
    "CameraConfig",
    "DetectionFaults",
    "ImagingConfig",
    "ImagingModel",
    "MarkerCameraHandles",
    "MarkerConfig",
    "MarkerPoseEstimator",
    "MarkerScene",
    "PlanarPoseToGeometryPose",
    "PoseVelocityEstimator",
    "VelocityFilterConfig",
    "add_marker_camera",
    "add_marker_scene",
    "calibrate_camera",
    "ippe_pose_from_corners",
    "marker_image",
    "planar_pose_from_corners",
    "write_marker_texture",
]
