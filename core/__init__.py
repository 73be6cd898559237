"""toolpuppet.core: the method as pure numpy math (no I/O, threads or clocks).

The public pieces scripts use:

    Animator, BodyPose      tool pose in, whole-body pose out (blend + arm IK)
    IKOnlyAnimator          the IK-only baseline the method is compared with
    MOTIONS, motion         built-in tool motions (pure functions of time)
    frame_metrics, compare  quality metrics of an animated session
"""

from .animator import Animator, BodyPose
from .baseline import IKOnlyAnimator
from .motions import MOTIONS, motion
from .quality import compare, frame_metrics

__all__ = ["Animator", "BodyPose", "IKOnlyAnimator", "MOTIONS", "motion", "compare", "frame_metrics"]
