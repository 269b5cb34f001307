#!/usr/bin/env python3
"""Regenerates configs/default.toml's [chassis.steering] table: rack position -> road-wheel angles.

Mean road-wheel angle = rack position / (steering ratio x pinion radius); left and right are split
with a partial Ackermann share between parallel steer (0) and full Ackermann (1), where full
Ackermann satisfies cot(outer) - cot(inner) = track / wheelbase. Positive rack steers left, so the
left wheel is the inner one. Usage: gen_steering_table.py [pinion_radius_m]
"""
import math
import sys

WHEELBASE, TRACK, RATIO, ACKERMANN = 2.986, 1.722, 16.0, 0.5
PINION = float(sys.argv[1]) if len(sys.argv) > 1 else 0.008
STROKE, POINTS = 0.08, 21


def inner_outer(mean):
    """Full-Ackermann pair with the given mean angle (mean > 0), by bisection."""
    f = lambda inner: 1 / math.tan(2 * mean - inner) - 1 / math.tan(inner) - TRACK / WHEELBASE
    a, b = mean, 2 * mean - 1e-12
    for _ in range(200):
        m = (a + b) / 2
        a, b = (a, m) if f(a) * f(m) <= 0 else (m, b)
    inner = (a + b) / 2
    return inner, 2 * mean - inner


def wheels(x):
    mean = x / (RATIO * PINION)
    if mean == 0:
        return 0.0, 0.0
    inner, outer = inner_outer(abs(mean))
    near, far = abs(mean) + ACKERMANN * (inner - abs(mean)), abs(mean) + ACKERMANN * (outer - abs(mean))
    return (near, far) if mean > 0 else (-far, -near)


xs = [-STROKE + 2 * STROKE * i / (POINTS - 1) for i in range(POINTS)]
pairs = [wheels(x) for x in xs]
row = lambda vals, digits: "[" + ", ".join(f"{v:.{digits}f}" for v in vals) + "]"
print("rack_position = " + row(xs, 3))
print("wheel_angle_left = " + row([p[0] for p in pairs], 6))
print("wheel_angle_right = " + row([p[1] for p in pairs], 6))
