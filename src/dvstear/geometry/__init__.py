"""Rigid-body geometry: transforms, rotations, dual quaternions, interpolation, frame graphs.

numpy and scipy only. Frame names follow ``a_T_b`` (maps points in ``b`` into ``a``).
"""

from dvstear.geometry.dualquat import DualQuaternion, quat_conjugate_wxyz, quat_multiply_wxyz
from dvstear.geometry.frames import FrameGraph, Inconsistency
from dvstear.geometry.interpolation import PoseSeries, interpolate_pose, interpolate_vectors
from dvstear.geometry.rotations import (
    align_quaternion_signs,
    average_quaternions_xyzw,
    average_rotations,
    average_transforms,
)
from dvstear.geometry.transforms import (
    RIGID_TOL,
    as_transform,
    check_transform,
    compose,
    invert,
    is_rigid,
    pose_fields_from_transform,
    pq_xyzw_from_transform,
    quat_wxyz_from_xyzw,
    quat_xyzw_from_wxyz,
    rotation_angle,
    rotation_angle_between,
    transform_error,
    transform_from_pose_msg,
    transform_from_pq_wxyz,
    transform_from_pq_xyzw,
    transform_from_rotation_translation,
    transform_points,
    translation_transform,
)

__all__ = [
    "RIGID_TOL",
    "DualQuaternion",
    "FrameGraph",
    "Inconsistency",
    "PoseSeries",
    "align_quaternion_signs",
    "as_transform",
    "average_quaternions_xyzw",
    "average_rotations",
    "average_transforms",
    "check_transform",
    "compose",
    "interpolate_pose",
    "interpolate_vectors",
    "invert",
    "is_rigid",
    "pose_fields_from_transform",
    "pq_xyzw_from_transform",
    "quat_conjugate_wxyz",
    "quat_multiply_wxyz",
    "quat_wxyz_from_xyzw",
    "quat_xyzw_from_wxyz",
    "rotation_angle",
    "rotation_angle_between",
    "transform_error",
    "transform_from_pose_msg",
    "transform_from_pq_wxyz",
    "transform_from_pq_xyzw",
    "transform_from_rotation_translation",
    "transform_points",
    "translation_transform",
]
