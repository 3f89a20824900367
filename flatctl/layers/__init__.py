"""Control layers: the :class:`Layer` abstraction and the two IC-TVO layers."""

from .anti_windup import AntiWindup
from .approximate import ApproximateOutputTVO, ApproximationWarning
from .base import BuildContext, Guard, Layer
from .direction import DirectionPreserving
from .input_tvo import InputTVO
from .laws import AnticipatingBarrier, StatefulBarrier
from .output_tvo import OutputTVO
from .peers import PeerOutputTVO

__all__ = [
    "AntiWindup",
    "AnticipatingBarrier",
    "ApproximateOutputTVO",
    "ApproximationWarning",
    "BuildContext",
    "DirectionPreserving",
    "Guard",
    "InputTVO",
    "Layer",
    "OutputTVO",
    "PeerOutputTVO",
    "StatefulBarrier",
]
