"""Plants and feedback controllers: each kind discretises itself to a :class:`DiscreteTF`.

Adding a kind is one new module with a frozen dataclass that satisfies
:class:`~ffopt.systems.base.LinearSystem`, plus its config model (``CONTRIBUTING.md``).
"""

from ffopt.systems.base import LinearSystem
from ffopt.systems.continuous import ContinuousTransferFunction
from ffopt.systems.discrete import DiscreteTransferFunction
from ffopt.systems.flexible import FlexibleMode, FlexiblePlant
from ffopt.systems.mass import RigidBodyMass
from ffopt.systems.zero import NoFeedback

__all__ = [
    "ContinuousTransferFunction",
    "DiscreteTransferFunction",
    "FlexibleMode",
    "FlexiblePlant",
    "LinearSystem",
    "NoFeedback",
    "RigidBodyMass",
]
