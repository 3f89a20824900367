"""Wire, build once, integrate, guard, return arrays: cascade, checks, simulate, integrators,
result."""
