"""flatctl: constrained control of differentially flat robots by IC-TVO.

Input-constrained time-varying optimization (Hall, Simpson-Porco and Schoellig): an output layer
that drives the gradient of a log-barrier surrogate along a Hurwitz target system, cascaded with an
input layer that keeps the applied input strictly inside time-varying actuator limits. Both layers
are ODEs built symbolically with CasADi; no solver runs at deployment.
"""

import sys

from . import _moved
from . import deploy as deploy  # gives Cascade its controller / generate_c / export_c methods
from .constraint import Constraint
from .engine.cascade import Cascade, CascadeBuilder
from .engine.network import FleetCascade
from .engine.result import Result
from .engine.simulate import simulate
from .errors import (
    AlgebraicLoopError,
    ConfigurationError,
    ConstraintViolation,
    FlatctlError,
    FlatctlWarning,
    FlatnessError,
    GeometryError,
    HorizonWarning,
    InfeasibleQPError,
    InfeasibleStartError,
    IntegrationError,
    MissingExtraError,
    NonConvexConstraintError,
    ReferenceSmoothnessError,
    ScenarioError,
    SingularityError,
    UnknownPluginError,
)
from .layers import (
    AnticipatingBarrier,
    AntiWindup,
    ApproximateOutputTVO,
    ApproximationWarning,
    DirectionPreserving,
    InputTVO,
    Layer,
    OutputTVO,
    PeerOutputTVO,
    StatefulBarrier,
)
from .model.barrier import LogBarrier, RelaxedLogBarrier, ScheduledLogBarrier
from .model.cost import Cost, Tracking
from .model.fleet import Fleet, StackedReference
from .model.reference import (
    BentLineReference,
    CircleReference,
    ConstantReference,
    Reference,
    SplineReference,
)
from .registry import (
    available_constraints,
    available_systems,
    load_constraint,
    load_system,
    register_constraint,
    register_system,
)
from .scenario.builder import Scenario, bundled_scenario, load_scenario
from .studies.sweep import sweep
from .system import FlatSystem
from .timevarying import TimeVarying, as_time_function

__version__ = "0.1.0"

_moved.install(sys.modules[__name__])  # old module paths (flatctl.simulate, ...) still import

__all__ = [
    "AlgebraicLoopError",
    "AntiWindup",
    "AnticipatingBarrier",
    "ApproximateOutputTVO",
    "ApproximationWarning",
    "BentLineReference",
    "Cascade",
    "CascadeBuilder",
    "CircleReference",
    "ConfigurationError",
    "ConstantReference",
    "Constraint",
    "ConstraintViolation",
    "Cost",
    "DirectionPreserving",
    "FlatSystem",
    "FlatctlError",
    "FlatctlWarning",
    "FlatnessError",
    "Fleet",
    "FleetCascade",
    "GeometryError",
    "HorizonWarning",
    "InfeasibleQPError",
    "InfeasibleStartError",
    "InputTVO",
    "IntegrationError",
    "Layer",
    "LogBarrier",
    "MissingExtraError",
    "NonConvexConstraintError",
    "OutputTVO",
    "PeerOutputTVO",
    "Reference",
    "ReferenceSmoothnessError",
    "RelaxedLogBarrier",
    "Result",
    "Scenario",
    "ScenarioError",
    "ScheduledLogBarrier",
    "SingularityError",
    "SplineReference",
    "StackedReference",
    "StatefulBarrier",
    "TimeVarying",
    "Tracking",
    "UnknownPluginError",
    "as_time_function",
    "available_constraints",
    "available_systems",
    "bundled_scenario",
    "load_constraint",
    "load_scenario",
    "load_system",
    "register_constraint",
    "register_system",
    "simulate",
    "sweep",
]
