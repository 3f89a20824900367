"""Shared test settings: hypothesis profiles chosen by the HYPOTHESIS_PROFILE variable.

``default`` keeps the whole suite within minutes on 2 cores; ``heavy`` runs many more examples
(``HYPOTHESIS_PROFILE=heavy pytest``).
"""

import os

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile(
    "default", max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "heavy", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
