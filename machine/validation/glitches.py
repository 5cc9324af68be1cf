"""Single-sample glitches in a measured machine-rig channel, left out before its contours.

The contour function (Fig. 20) keeps each revolution's extreme sample, so one spike of a
load cell or a Hall sensor (a DAQ glitch, a pickup from the motor drive) becomes a contour
point and, interpolated to its neighbours, an error over two revolutions: on a foreign
recording one 4 kN sample on one foot raised E_F from 5 N to 364 N. The machine's response
is band-limited far below the sample rate (the drum turns at most ~27 revolutions per
second, the suspension modes lie under 10 Hz), so a run of one or two samples far from the
median of its five-sample neighbourhood is not a response of the machine.

A sample is a glitch when it lies further from that running median than both
`NOISE_DEVIATIONS` robust standard deviations of all samples' distances from it (the
sensor noise: Gaussian noise, even quantised, does not pass it) and `RANGE_FRACTION` of
the channel's robust range (a noise-free channel has no noise scale of its own). A median
of five passes steps and ramps unchanged and removes runs of at most two samples, so a
sensor that jumps and stays is not taken for a glitch. Glitches are replaced by that
median and reported by the validation's summary.
"""
from __future__ import annotations

import numpy as np

WINDOW = 5                 # samples of the running median (removes runs of up to 2)
NOISE_DEVIATIONS = 12.0    # robust standard deviations of the distance from it
RANGE_FRACTION = 0.05      # of the channel's 0.5-99.5 % range


def remove_glitches(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values with glitches replaced by the running median, indices of the glitches)."""
    from scipy.ndimage import median_filter

    x = np.asarray(values, dtype=np.float64)
    if x.size < WINDOW:
        return x, np.empty(0, dtype=np.int64)
    med = median_filter(x, size=WINDOW, mode="nearest")
    dist = np.abs(x - med)
    noise = 1.4826 * float(np.median(dist))
    lo, hi = np.percentile(x, [0.5, 99.5])
    limit = max(NOISE_DEVIATIONS * noise, RANGE_FRACTION * float(hi - lo))
    where = np.flatnonzero(dist > limit) if limit > 0 else np.empty(0, dtype=np.int64)
    if where.size == 0:
        return x, where
    out = x.copy()
    out[where] = med[where]
    return out, where
