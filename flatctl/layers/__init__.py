"""Control layers: the :class:`Layer` abstraction and the two IC-TVO layers."""

from .base import BuildContext, Guard, Layer
from .input_tvo import InputTVO
from .output_tvo import OutputTVO

__all__ = ["BuildContext", "Guard", "InputTVO", "Layer", "OutputTVO"]
