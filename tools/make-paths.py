#!/usr/bin/env python3
"""Writes the sampled paths of fixtures/paths/ from their formulas (issue 20).

Run from the repository root: python3 tools/make-paths.py. tests/trajectory.rs checks every
row of the committed files against the same formulas, so a hand edit shows there.

Both paths start and end at rest, as a logged path does: the shape's parameter u runs 0 -> 1
with a speed that rises and falls over the first and last RAMP_S seconds as (1 - cos)/2
(continuous speed and acceleration), constant in between.
"""
import math
import os
import random

RAMP_S = 2.0

def progress(t, total_s):
    """u(t) in [0, 1]: the integral of the ramped speed profile, normalised."""
    def ramp(s):
        return s / 2.0 - RAMP_S * math.sin(math.pi * s / RAMP_S) / (2.0 * math.pi)
    cruise = total_s - RAMP_S
    if t < RAMP_S:
        g = ramp(t)
    elif t > total_s - RAMP_S:
        g = cruise - ramp(total_s - t)
    else:
        g = RAMP_S / 2.0 + (t - RAMP_S)
    return g / cruise

def write(name, comment, rows):
    path = os.path.join("fixtures", "paths", name)
    with open(path, "w") as f:
        f.write(f"# {comment}\n# Made by tools/make-paths.py.\n")
        f.write("t_s,x_m,y_m,z_m\n")
        for t, x, y, z in rows:
            f.write(f"{t!r},{x!r},{y!r},{z!r}\n")

def noisy(k, rng):
    """A logged-looking path for the held-out sweep: a slow S-curve across the world's y axis
    (x from -1.5 to 1.5 m, y = 2 + 0.6 sin) in 24 s with 1 mm of seeded Gaussian noise on every
    coordinate, at 20 Hz."""
    t = 0.05 * k
    u = progress(t, 24.0)
    x = -1.5 + 3.0 * u
    y = 2.0 + 0.6 * math.sin(2.0 * math.pi * u)
    z = 0.3 + 0.1 * math.sin(math.pi * u)
    return (t, x + rng.gauss(0.0, 0.001), y + rng.gauss(0.0, 0.001), z + rng.gauss(0.0, 0.001))

def figure_eight(k):
    """2 m x 1 m in 20 s about (3, 2, 0.35): x = 3 + sin(2 pi u), y = 2 + 0.5 sin(4 pi u)."""
    t = 0.05 * k
    a = 2.0 * math.pi * progress(t, 20.0)
    return (t, 3.0 + math.sin(a), 2.0 + 0.5 * math.sin(2.0 * a), 0.35)

def spiral(k):
    """r = 0.8 m about (3, 2), 1.5 turns in 24 s, climbing 0.15 -> 0.55 m."""
    t = 0.1 * k
    u = progress(t, 24.0)
    a = 3.0 * math.pi * u
    return (t, 3.0 + 0.8 * math.cos(a), 2.0 + 0.8 * math.sin(a), 0.15 + 0.4 * u)

write("figure-eight.csv", "A figure-eight 2 m x 1 m in 20 s at z = 0.35 m, every 50 ms, from rest to rest.",
      [figure_eight(k) for k in range(401)])
write("spiral.csv", "A spiral of 0.8 m climbing 0.4 m over 1.5 turns in 24 s, every 100 ms, from rest to rest.",
      [spiral(k) for k in range(241)])
rng = random.Random(20)
write("held-out-noisy.csv", "Held out (issue 20): an S-curve across the y axis in 24 s at 20 Hz, 1 mm noise (seed 20).",
      [noisy(k, rng) for k in range(481)])
