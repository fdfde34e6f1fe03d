"""References: sequences of tasks sampled at the loop's sample time."""

from ffopt.reference.base import Reference, ReferenceSignal
from ffopt.reference.point_to_point import Move, PointToPointSequence
from ffopt.reference.profile import FourthOrderProfile, Limits, fourth_order_profile

__all__ = [
    "FourthOrderProfile",
    "Limits",
    "Move",
    "PointToPointSequence",
    "Reference",
    "ReferenceSignal",
    "fourth_order_profile",
]
