"""Variable keys of the graph: one documented letter per variable type (``gtsam.symbol``).

- ``x``: a drone pose (``gtsam.Pose3``, body in the base frame); index
  ``drone_index << 32 | keyframe_index``, so a key names its drone without a lookup.
- ``l``: an emitter position (``gtsam.Point3``, base frame); a re-initialised emitter gets a
  new index (an iSAM2 key is never reused).
- ``b``: the offset (float, metres) of one TDOA pair in its pseudo-range form
  (:func:`rfgraph.factors.tdoa_pseudorange_factors`): a nuisance the solve minimises out.
- ``v``: an Odometry message's body velocity (``gtsam.Point3``, m/s, log format v1.2), a
  nuisance variable held by its measured value (:mod:`rfgraph.graph.builders.fdoa`); index
  ``drone_index << 32 | message_index``.
"""

from __future__ import annotations

import gtsam
import numpy as np

POSE_CHAR = "x"
EMITTER_CHAR = "l"
OFFSET_CHAR = "b"
VELOCITY_CHAR = "v"


def pose_key(drone_index: int, keyframe_index: int) -> int:
    """Key of keyframe ``keyframe_index`` of drone number ``drone_index``."""
    return gtsam.symbol(POSE_CHAR, (drone_index << 32) | keyframe_index)


def emitter_key(emitter_index: int) -> int:
    """Key of emitter number ``emitter_index``."""
    return gtsam.symbol(EMITTER_CHAR, emitter_index)


def offset_key(tdoa_index: int) -> int:
    """Key of the offset of TDOA measurement number ``tdoa_index``."""
    return gtsam.symbol(OFFSET_CHAR, tdoa_index)


def velocity_key(drone_index: int, message_index: int) -> int:
    """Key of the body velocity of the drone's Odometry message number ``message_index``."""
    return gtsam.symbol(VELOCITY_CHAR, (drone_index << 32) | message_index)


def is_velocity_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == VELOCITY_CHAR


def is_emitter_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == EMITTER_CHAR


def is_offset_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == OFFSET_CHAR


def is_pose_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == POSE_CHAR


def drone_index_of(key: int) -> int:
    """The drone number of a pose key (see :func:`pose_key`)."""
    return gtsam.Symbol(key).index() >> 32


def point_in(values: gtsam.Values, key: int) -> np.ndarray:
    """The base-frame position at ``key``: an emitter's point or a pose's translation."""
    if is_emitter_key(key):
        return np.asarray(values.atPoint3(key))
    return np.asarray(values.atPose3(key).translation())
