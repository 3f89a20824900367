"""Shared test settings: hypothesis profiles chosen by the HYPOTHESIS_PROFILE variable.

``default`` keeps the whole suite within minutes on 2 cores and is derandomized (CI sees the same
examples every run); ``heavy`` runs many more examples
(``HYPOTHESIS_PROFILE=heavy pytest``).
"""

import os

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

# simulate(jit=None) runs on CasADi's virtual machine in tests: hundreds of one-off cascades would
# each compile a library (the compiled path is tested with jit=True, tests/test_compiled.py).
os.environ.setdefault("FLATCTL_COMPILE", "0")

settings.register_profile(
    "default",
    max_examples=15,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "heavy", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
