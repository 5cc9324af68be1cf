"""How far a fast simulation's envelopes are from a reference run's (benchmarks/machine_speed.py).

Two measures, both relative to the reference's dynamic range (its largest envelope
excursion from the signal's first value), the largest over the upper and lower envelope
and over time from `t_from` to half a second before the end:

- "envelope": the running maximum (minimum) over a window of one drum revolution centred
  on each instant. It moves by at most the largest difference of the two signals, so it
  measures the signals' difference and nothing else;
- "contour": the paper's contour of Fig. 20 (`washlab.machine.validation.contour`), as the validation
  uses it. Its anchors are the segment maxima, and a segment whose largest sample sits on
  a flank at its start, nearly equal to a peak at its end, switches anchor for a tiny
  change of the signal: the contour then moves by a good part of the flank's drop. On the
  1000 rpm ramp a 1 ms run and a 0.5 ms run, whose P_TC z signals differ by 8 um at most
  around 11.7 s, have contours 103 um apart there (2.3 % of the 4.5 mm range, the
  envelope measure 0.3 %). Both are reported; a change of the contour measure alone is
  no change of the simulation.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.validation.contour import contour, rotation_phase

SIGNALS = ("force_LF", "force_LB", "force_RF", "force_RB", "disp_x", "disp_y", "disp_z")
MEASURES = ("envelope", "contour")


def running_envelope(t, x, omega, at, *, lower: bool = False) -> np.ndarray:
    """Max (min, if lower) of x over the samples within half a revolution of each time in
    `at` (revolutions from the integral of |omega| / 2 pi)."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    phase = rotation_phase(t, np.asarray(omega, float))
    centre = np.interp(at, t, phase)
    lo = np.searchsorted(phase, centre - 0.5, side="left")
    hi = np.maximum(np.searchsorted(phase, centre + 0.5, side="right"), lo + 1)
    reduce = np.minimum if lower else np.maximum
    return np.array([reduce.reduce(x[a:b]) for a, b in zip(lo, hi)])


def envelope_deviations(test: dict, ref: dict, rate: float, speed, *, measure: str = "envelope",
                        t_from: float = 1.0, step: float = 0.02, signals=SIGNALS) -> dict:
    """{signal: (largest relative difference, its time)} of the test run's envelopes from
    the reference run's (not the validation's E_D, E_F, E_M against a measurement:
    `washlab.machine.validation.envelope.envelope_errors`). test, ref: signal name ->
    samples at `rate` (Hz) from t = 0; speed(t): the drum speed, rad/s."""
    if measure not in MEASURES:
        raise ValueError(f"measure '{measure}': one of {', '.join(MEASURES)}")
    n = min(len(test[signals[0]]), len(ref[signals[0]]))
    t = np.arange(n) / rate
    w = np.asarray(speed(t), float)
    grid = np.arange(t_from, t[-1] - 0.5, step)
    out = {}
    for name in signals:
        a, b = np.asarray(test[name], float)[:n], np.asarray(ref[name], float)[:n]
        worst = (0.0, float("nan"))
        for lower in (False, True):
            if measure == "envelope":
                ea = running_envelope(t, a, w, grid, lower=lower)
                eb = running_envelope(t, b, w, grid, lower=lower)
            else:
                ea = contour(t, a, w, lower=lower).at(grid)
                eb = contour(t, b, w, lower=lower).at(grid)
            span = np.nanmax(np.abs(eb - b[0]))
            err = np.abs(ea - eb) / span
            k = int(np.nanargmax(err))
            if err[k] > worst[0]:
                worst = (float(err[k]), float(grid[k]))
        out[name] = worst
    return out
