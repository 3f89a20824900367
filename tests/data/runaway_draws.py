"""Find the campaign draws where the plain input layer's nominal input runs away.

A draw qualifies when, with ``output_weight = 0`` (the plain input layer), the run ends in
``IntegrationError`` with a nominal input over 1000 times its bound; the test
``tests/test_saturation.py::test_a_runaway_nominal_input_that_ended_in_an_integration_error_now_completes``
runs every draw listed in ``runaway_draws.json`` with the default output weight. Regenerate::

    python tests/data/runaway_draws.py --seed 0 --n 100 > tests/data/runaway_draws.json
"""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

import flatctl as fc
from flatctl.errors import FlatctlError, IntegrationError
from flatctl.studies.campaign import generate_scenario


def runaway(seed: int, index: int) -> bool:
    """Whether draw ``index`` of ``seed`` is a runaway of the plain input layer."""
    scenario = generate_scenario(seed, index)
    layer = scenario.cascade.layers[-1]
    if not isinstance(layer, fc.InputTVO):
        return False
    layer.output_weight = 0.0
    try:
        fc.simulate(  # as the campaign runs it: no JIT, no reference checks
            scenario.cascade,
            scenario.x0,
            scenario.t_final,
            check=False,
            **{"jit": False, **scenario.simulation},
        )
    except IntegrationError as exc:
        partial = exc.partial
        if partial is None or partial.u_nominal.size == 0:
            return False
        bound = np.max(np.abs(np.concatenate([partial.input_upper, partial.input_lower])), axis=0)
        return bool(np.any(np.max(np.abs(partial.u_nominal), axis=0) > 1e3 * bound))
    except FlatctlError:
        return False
    return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n", type=int, default=100)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    draws = [{"seed": args.seed, "index": i} for i in range(args.n) if runaway(args.seed, i)]
    command = f"python tests/data/runaway_draws.py --seed {args.seed} --n {args.n}"
    print(json.dumps({"command": command, "draws": draws}, indent=1))


if __name__ == "__main__":
    main()
