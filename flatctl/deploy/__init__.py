"""What runs on a robot: the sampled-data controller and the C export with its templates (``c/``).

Importing this package (``import flatctl`` does) gives :class:`~flatctl.engine.cascade.Cascade` its
deployment methods (``cascade.controller``, ``cascade.generate_c``, ``cascade.export_c``) through
:func:`~flatctl.engine.cascade.register_deployment`, so the engine never imports deployment.
"""

from ..engine.cascade import register_deployment
from .controller import SampledController, generate_c
from .export import export_c

register_deployment(controller=SampledController, generate_c=generate_c, export_c=export_c)

__all__ = ["SampledController", "export_c", "generate_c"]
