"""Handover data: synthetic recordings, the tracker noise model, training targets, prefix batching.

Submodules: :mod:`~jaxho.data.synthetic`, :mod:`~jaxho.data.sensor`, :mod:`~jaxho.data.targets`,
:mod:`~jaxho.data.batching` (and :mod:`~jaxho.data.real`, imported on its own).
"""

from jaxho.data import batching, sensor, synthetic, targets
from jaxho.data.batching import SHARES, FrameWeightConfig, TrainingSet, frame_weights, prefixes, share_lengths
from jaxho.data.sensor import LANDMARK_ORDER, SensorConfig, hold_last_valid
from jaxho.data.synthetic import HandoverDataset, SceneConfig, generate, to_camera_frame, to_robot_frame
from jaxho.data.targets import ROBOT_INIT, RobotInit, TargetConfig, Targets, decode_absolute, encode_absolute

__all__ = [
    "batching", "sensor", "synthetic", "targets",
    "SHARES", "FrameWeightConfig", "TrainingSet", "frame_weights", "prefixes", "share_lengths",
    "LANDMARK_ORDER", "SensorConfig", "hold_last_valid",
    "HandoverDataset", "SceneConfig", "generate", "to_camera_frame", "to_robot_frame",
    "ROBOT_INIT", "RobotInit", "TargetConfig", "Targets", "decode_absolute", "encode_absolute",
]
