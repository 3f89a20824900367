"""Baseline controllers on the same problem objects as the IC-TVO cascade.

:class:`NMPC` is the comparison the paper makes (section V): nonlinear model predictive control by
multiple shooting, solved once per sample by a CasADi NLP solver, with the same system, cost and
constraints. It runs through :func:`flatctl.simulate` exactly like a cascade and returns the same
:class:`~flatctl.engine.result.Result`.

:class:`CBFQP` is the controller a robotics user would try first: a flatness-based tracking law
with a control-barrier-function QP safety filter, one small QP per sample, on the same problem
objects and through the same :func:`flatctl.simulate`.
"""

from .cbf_qp import CBFQP
from .nmpc import NMPC

__all__ = ["CBFQP", "NMPC"]
