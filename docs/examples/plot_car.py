"""
A car: dynamic extension, a reparametrised input, a moving obstacle
===================================================================

python-control's kinematic bicycle is not 0-flat as written (state ``(px, py, th)``, inputs the
speed and the steering angle: 3 states for 2 flat outputs of order 2) and its steering enters
through ``tan(delta)``, not affinely. Two changes make it a :class:`flatctl.FlatSystem`:

- **dynamic extension**: the speed becomes a state and its derivative, the acceleration, the
  input (``x = (px, py, th, v)``, 4 = 2 x 2 states);
- **reparametrised input**: the second input is ``kappa = tan(delta)``, in which the dynamics
  are affine; ``|delta| <= 0.5`` rad is then the exact box ``|kappa| <= tan 0.5``.

The car changes lane (3.5 m over 40 m at 10 m/s) to pass a slower car, a disc of radius 1.5 m
moving at 5 m/s that the reference runs through, kept out by
:class:`flatctl.constraints.KeepOutDisc`. The layers are built with no tuning argument (their
defaults come from the problem: the reference, the constraints and the input limits), and the
NMPC runs on the same problem objects. See :doc:`/tutorials/car`.
"""

# sphinx_gallery_start_car
import casadi as ca
import numpy as np

import flatctl as fc
from flatctl.baselines import NMPC
from flatctl.constraints import Box, KeepOutDisc, SpeedLimit
from flatctl.plotting import plot_comparison


class KinematicCar(fc.FlatSystem):
    """Kinematic bicycle, speed as a state: ``x = (px, py, th, v)``, ``u = (a, kappa)``."""

    states = ("px", "py", "th", "v")
    inputs = ("a", "kappa")  # kappa = tan(steering angle)
    outputs = ("px", "py")  # the rear axle's position
    output_units = ("m", "m")
    input_units = ("m/s^2", "1")
    planar_position = True
    order = 2

    def __init__(self, wheelbase: float = 3.0) -> None:
        super().__init__()
        self.wheelbase = float(wheelbase)

    def dynamics(self, x, u):
        th, v = x[2], x[3]
        return ca.vertcat(v * ca.cos(th), v * ca.sin(th), v * u[1] / self.wheelbase, u[0])

    def forward(self, x, u):  # (z, v) = ((p, pdot), pddot)
        th, v = x[2], x[3]
        e, n = ca.vertcat(ca.cos(th), ca.sin(th)), ca.vertcat(-ca.sin(th), ca.cos(th))
        return ca.vertcat(x[0], x[1], v * e), u[0] * e + v**2 * u[1] / self.wheelbase * n

    def reverse(self, z, v):
        pdot = z[2:4]
        s = ca.sqrt(pdot[0] ** 2 + pdot[1] ** 2)
        a = (pdot[0] * v[0] + pdot[1] * v[1]) / s
        kappa = self.wheelbase * (pdot[0] * v[1] - pdot[1] * v[0]) / s**3
        return ca.vertcat(z[0], z[1], ca.atan2(pdot[1], pdot[0]), s), ca.vertcat(a, kappa)

    def regular(self, x):  # the maps divide by the speed: keep it positive
        return x[3]


car = KinematicCar()
car.verify()
# sphinx_gallery_end_car

# %%
# The lane change, the slower car and the limits. The reference is a cubic spline through the
# smooth step; the NMPC's runs 2 s further, so its horizon does not see the reference stop.
# sphinx_gallery_start_problem
speed, width, length, start = 10.0, 3.5, 40.0, 10.0
t_final = (start + length) / speed + 2.0


def lane(t_end: float) -> fc.SplineReference:
    times = np.arange(0.0, t_end + 1e-9, 0.25)
    xi = np.clip((speed * times - start) / length, 0.0, 1.0)
    lateral = width * xi**3 * (10 - 15 * xi + 6 * xi**2)  # the quintic smooth step
    return fc.SplineReference(times, np.c_[speed * times, lateral])


reference = lane(t_final)
meet = start + 0.4 * length  # the reference is 1.1 m off the first lane here: inside the disc


def obstacle(t):
    return (meet - 5.0 * meet / speed + 5.0 * t, 0.0 * t)


keep_out = KeepOutDisc(obstacle, radius=1.5, towards=reference)
steering = Box(lower=[-2.0, -np.tan(0.5)], upper=[2.0, np.tan(0.5)])  # |a| <= 2, |delta| <= 0.5
speeds = SpeedLimit(s_min=2.0, s_max=15.0, state="v", input="a").bind(car)
x0 = np.array([0.0, 0.0, 0.0, speed])
# sphinx_gallery_end_problem

# %%
# IC-TVO with default layers, and the NMPC on the same objects.
# sphinx_gallery_start_run
cascade = fc.Cascade(
    car,
    [
        fc.OutputTVO(fc.Tracking(reference), [keep_out]),
        fc.InputTVO([steering, speeds]),
    ],
)
result = fc.simulate(cascade, x0, t_final, jit=False, check=False)
result.meta["controller"] = "IC-TVO"
nmpc = NMPC(
    car,
    fc.Tracking(lane(t_final + 2.0)),
    [keep_out],
    [steering, speeds],
    horizon=30,
    dt=1 / 30,
    weight=10.0,
    input_weight=0.01,
    terminal_weight=10.0,
)
baseline = fc.simulate(nmpc, x0, t_final)
baseline.meta["controller"] = "NMPC"


def rmse(r: fc.Result) -> float:
    return float(np.sqrt(np.mean(np.sum((r.y - reference.numeric(r.times)) ** 2, axis=1))))


ratio = rmse(result) / rmse(baseline)
print(f"RMSE IC-TVO {rmse(result):.3f} m, NMPC {rmse(baseline):.3f} m (ratio {ratio:.2f})")
worst = result.max_violation(), baseline.max_violation()
print(f"largest constraint value IC-TVO {worst[0]:.2e}, NMPC {worst[1]:.2e}")
print(f"largest steering angle IC-TVO {np.degrees(np.arctan(abs(result.u[:, 1]).max())):.1f} deg")
print(f"whole run IC-TVO {result.meta['wall_s']:.2f} s, NMPC {baseline.meta['wall_s']:.2f} s")
# sphinx_gallery_end_run

# %%
# The path with the separating half-space at a few times (darker later), the outputs and the
# inputs with their bounds. The trajectory figure is wider than tall, so its axes are not to the
# same scale.
# sphinx_gallery_multi_image = "single"
figures = plot_comparison({"IC-TVO": result, "NMPC": baseline}, title="car")
