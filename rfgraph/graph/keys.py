"""Variable keys of the graph: one documented letter per variable type (``gtsam.symbol``).

- ``x``: a drone pose (``gtsam.Pose3``, body in the base frame); index
  ``drone_index << 32 | keyframe_index``, so a key names its drone without a lookup.
- ``l``: an emitter position (``gtsam.Point3``, base frame); a re-initialised emitter gets a
  new index (an iSAM2 key is never reused).
- ``b``: the offset (float, metres) of one TDOA pair in its pseudo-range form
  (:func:`rfgraph.factors.tdoa_pseudorange_factors`): a nuisance the solve minimises out.
- ``a``: a free-running receiver's take-off clock state (``Vector2`` ``[c·δ, c·β]``, m and
  m/s) at its Clock message's stamp; index the drone's number (:mod:`rfgraph.graph.clocks`).
- ``c``: the clock's accumulated noise at a keyframe (``Vector2``, m and m/s); index that of
  the keyframe's pose key, so a clock state names its pose.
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
CLOCK_ANCHOR_CHAR = "a"
CLOCK_CHAR = "c"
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


def clock_anchor_key(drone_index: int) -> int:
    """Key of the take-off clock state of drone number ``drone_index``."""
    return gtsam.symbol(CLOCK_ANCHOR_CHAR, drone_index)


def clock_key(pose: int) -> int:
    """Key of the clock state (accumulated noise) at the keyframe whose pose key is ``pose``."""
    return gtsam.symbol(CLOCK_CHAR, gtsam.Symbol(pose).index())


def is_clock_key(key: int) -> bool:
    """Whether ``key`` is a clock state (take-off or per keyframe)."""
    return chr(gtsam.Symbol(key).chr()) in (CLOCK_ANCHOR_CHAR, CLOCK_CHAR)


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
