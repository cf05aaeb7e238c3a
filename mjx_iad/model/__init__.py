"""The motion prior network: a PTv3-style backbone, motion and segmentation heads, and the Eq. 6 loss."""

from mjx_iad.model.backbone import PointTransformer
from mjx_iad.model.config import BackboneConfig, HeadConfig, MotionPriorConfig
from mjx_iad.model.heads import global_motion, joint_motion, local_motion, rotation_from_6d
from mjx_iad.model.losses import LossConfig, geodesic_distance, hypothesis_loss, motion_prior_loss
from mjx_iad.model.motion_prior import Motion, MotionPrior, Prediction, count_parameters
from mjx_iad.model.serialization import serialize

__all__ = [
    "BackboneConfig",
    "HeadConfig",
    "LossConfig",
    "Motion",
    "MotionPrior",
    "MotionPriorConfig",
    "PointTransformer",
    "Prediction",
    "count_parameters",
    "geodesic_distance",
    "global_motion",
    "hypothesis_loss",
    "joint_motion",
    "local_motion",
    "motion_prior_loss",
    "rotation_from_6d",
    "serialize",
]
