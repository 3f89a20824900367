"""flatctl: constrained control of differentially flat robots by IC-TVO.

Input-constrained time-varying optimization (Hall, Simpson-Porco and Schoellig): an output layer
that drives the gradient of a log-barrier surrogate along a Hurwitz target system, cascaded with an
input layer that keeps the applied input strictly inside time-varying actuator limits. Both layers
are ODEs built symbolically with CasADi; no solver runs at deployment.
"""

from .barrier import LogBarrier, RelaxedLogBarrier, ScheduledLogBarrier
from .cascade import Cascade, CascadeBuilder
from .constraint import Constraint
from .cost import Cost, Tracking
from .errors import (
    AlgebraicLoopError,
    ConfigurationError,
    ConstraintViolation,
    FlatctlError,
    FlatctlWarning,
    FlatnessError,
    GeometryError,
    InfeasibleStartError,
    IntegrationError,
    NonConvexConstraintError,
    ReferenceSmoothnessError,
    ScenarioError,
    SingularityError,
    UnknownPluginError,
)
from .fleet import Fleet, StackedReference
from .layers import ApproximateOutputTVO, ApproximationWarning, InputTVO, Layer, OutputTVO
from .reference import CircleReference, ConstantReference, Reference, SplineReference
from .registry import (
    available_constraints,
    available_systems,
    load_constraint,
    load_system,
    register_constraint,
    register_system,
)
from .result import Result
from .scenario import Scenario, bundled_scenario, load_scenario
from .simulate import simulate
from .sweep import sweep
from .system import FlatSystem
from .timevarying import TimeVarying, as_time_function

__version__ = "0.1.0"

__all__ = [
    "AlgebraicLoopError",
    "ApproximateOutputTVO",
    "ApproximationWarning",
    "Cascade",
    "CascadeBuilder",
    "CircleReference",
    "ConfigurationError",
    "ConstantReference",
    "Constraint",
    "ConstraintViolation",
    "Cost",
    "FlatSystem",
    "FlatctlError",
    "FlatctlWarning",
    "FlatnessError",
    "Fleet",
    "GeometryError",
    "InfeasibleStartError",
    "InputTVO",
    "IntegrationError",
    "Layer",
    "LogBarrier",
    "NonConvexConstraintError",
    "OutputTVO",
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
