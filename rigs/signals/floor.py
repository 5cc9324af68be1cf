"""The floor of a signal: does a record's motion or force rise above what its sensor
alone gives?

A stroke far below the displacement sensor's noise or resolution (1e-9 mm on an LVDT), or
a force below the load cell's (a specimen that was not there), still averages into a
cycle; the fit then shapes its models to the sensor and leaves their parameters on their
bounds. So each averaged signal is compared with its own floor, in its own unit (the
rule is scale-free: a 20 N damper and a 20 kN one, a record in mm and one in m, are
judged alike):

- the floor is the larger of the signal's sample noise (rms, from third differences of
  its samples: `steady.sample_noise`, blind to offset, drift and the slow waveform) and
  its step (`value_step`: for a quantised signal, whose every change between samples is
  a whole number of one step, that step: an ADC's least bit, an encoder's counts, the
  resolution a sensor reports; 0 for an unquantised one). No archive or channel map
  declares a sensor's resolution or noise, so both come from the signal itself. (And at
  least the float spacing of its largest value: a constant signal's average is constant
  to rounding.) A signal whose samples all hold one value is refused as a dead channel
  before any of this (`check_changes`, called as the averaging reads the signals);
- the periodic part is the amplitude of the averaged cycle, sqrt 2 times its rms about
  its mean (a sine's amplitude; a friction force's square wave or a lifting foot's
  clipped force counts in full, not only its fundamental);
- a periodic part not above FLOOR_MULTIPLE times the floor is refused, naming the file,
  the signal and both figures.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.signals.steady import sample_noise

__all__ = ["FLOOR_MULTIPLE", "value_step", "check_changes", "periodic_amplitude",
           "check_floor"]

# A periodic part must exceed this many times the floor. White noise reaches 5 of its
# deviations in one sample of 1.7 million, more samples than a rig record holds, so a
# periodic part of that size is not the noise's own extremes, and the loop it traces keeps
# its shape sample by sample; below it a single period is mostly sensor noise. Averaging
# the periods lowers the random part but not the sensor's resolution (a quantiser locked
# to the sample clock gives the same staircase every period) nor its errors at that level,
# which the fit cannot tell from the specimen. For a quantised signal, 5 steps make a
# stroke of 10 levels: fewer, and the loop is the quantiser's staircase. The shipped
# records lie 14 to 4700 times above their floors.
FLOOR_MULTIPLE = 5.0
# A signal is quantised with step q when this share of its changes between samples lie
# within GRID_TOL steps of a whole number of q: float rounding of the unit conversion is
# 1e-12 steps, a noisy unquantised signal's changes are near whole multiples of its
# smallest one by chance in about 2 % of them; a few repaired or interpolated samples
# (a dropout filled by the logger) are allowed for.
GRID_TOL, GRID_SHARE = 0.01, 0.99


def value_step(values: np.ndarray) -> float:
    """The quantisation step of `values`: the smallest change between consecutive samples
    that differ, if (nearly) every change is a whole number of it; else 0 (an unquantised
    signal, or one whose changes are no grid: a clean sine a few samples a period).

    The smallest change, not a typical one: a quantised signal shows its step where it
    turns or rests in its noise. Two quantisers in a row (a sensor's steps rounded again
    to an ADC's least bit) make no single grid and give 0: the noise then sets the floor."""
    change = np.abs(np.diff(np.asarray(values, dtype=np.float64)))
    change = change[change > 0]
    if not change.size:
        return 0.0
    step = float(change.min())
    steps = change / step
    on_grid = np.abs(steps - np.round(steps)) <= GRID_TOL
    return step if on_grid.mean() >= GRID_SHARE else 0.0


def check_changes(where: str | Path, signal: str, unit: str, samples: np.ndarray) -> None:
    """Refuse a signal whose samples all hold one value (a dead or disconnected channel,
    a stroke the ADC rounds away entirely), naming the file, the signal and the value."""
    samples = np.asarray(samples, dtype=np.float64)
    if samples.size and np.ptp(samples) == 0:
        raise RecordingError(where, f"all its {samples.size} samples hold the one value "
                                    f"{samples[0]:.6g} {unit}: the {signal} does not change "
                                    f"(a dead or disconnected channel?)", channel=signal)


def periodic_amplitude(cycle_values: np.ndarray) -> float:
    """sqrt 2 times the rms of an averaged cycle about its mean: a sine's amplitude."""
    y = np.asarray(cycle_values, dtype=np.float64)
    return float(np.sqrt(2.0) * np.std(y))


def check_floor(where: str | Path, signal: str, unit: str, cycle_values: np.ndarray,
                samples: np.ndarray, multiple: float = FLOOR_MULTIPLE) -> dict[str, Any]:
    """The record of `signal`'s floor check (for the cycle's provenance): its averaged
    cycle `cycle_values` against the floor of its recorded `samples`, both in `unit`. A
    periodic part not above `multiple` times the floor: a RecordingError naming the file
    `where`, the signal, its periodic part and its floor."""
    samples = np.asarray(samples, dtype=np.float64)
    noise, step = sample_noise(samples), value_step(samples)
    floor = max(noise, step, float(np.spacing(np.max(np.abs(samples)))))
    amplitude = periodic_amplitude(cycle_values)
    record = {"periodic_amplitude": amplitude, "noise": noise, "step": step, "floor": floor,
              "unit": unit, "ratio": amplitude / floor if floor > 0 else None}
    if amplitude > multiple * floor:
        return record
    quantum = (f"its quantisation step, {step:.3g} {unit}" if step > 0
               else "its quantisation step (none found)")
    raise RecordingError(
        where, f"its periodic part, {amplitude:.3g} {unit} (the amplitude of the averaged "
               f"cycle: sqrt 2 times its rms), does not rise above {multiple:g} times its "
               f"floor of {floor:.3g} {unit}, the larger of its sample noise, "
               f"{noise:.3g} {unit} rms, and {quantum} (FLOOR_MULTIPLE): what the record "
               f"holds of the {signal} is its sensor's noise and resolution, not the "
               f"specimen's. Look at the stroke (too small for the sensor?), the sensor's "
               f"range (far too large for the specimen?) and the channel (dead or "
               f"disconnected?); docs/averaging.md, \"Floor\"", channel=signal)
