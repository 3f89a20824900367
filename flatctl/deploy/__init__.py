"""What runs on a robot: the sampled-data controller and the C export with its templates
(``c/``)."""

from .controller import SampledController, generate_c

__all__ = ["SampledController", "generate_c"]
