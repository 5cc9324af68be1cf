"""Declared experiment conditions against what the averaged cycle measures.

A recording's conditions come from its raw file's properties through the channel map, and
nothing in the file checks them: a flipped byte turns a 2 mm `excitation_amplitude` into
126.976 m, a wrong unit in the map turns 180 N of preload into 180 kN. Where the signals
measure a condition, the declared value is compared with the measured one by one rule
(`compare_declared`, for every condition alike):

| condition | measured as |
|---|---|
| `excitation_frequency` | the refined frequency of the steady part (the declared one is also where its spectral line is looked for: rigs/signals/fundamental.py) |
| `excitation_amplitude` | the amplitude of the fundamental of the averaged displacement |
| `preload` (foot rig) | the averaged force at the centre of the stroke: the mean of its values at phases 0 and 1/2, where the displacement's fundamental passes its mean upwards and downwards |

Why these measures. The rigs excite a sine, and what a controller is told is the sine's
amplitude: the fundamental is that, unmoved by the harmonics a servo or a backlash adds to
the stroke and by the noise left in the average (half the peak-to-peak of the averaged
displacement is pulled up by that noise's extremes: by 26 % in a test record of 16
periods whose stroke is 2 noise deviations).
A preload is the static force about which the rig strokes the specimen: the mean force
over the cycle is not it for a progressive foot (the shipped foot's 0.5 mm stroke about
its 0.28 mm static compression gives a mean force of 1258 N on a 180 N preload), while at
the centre of the stroke the viscous and hysteretic parts, odd in the velocity, cancel
between the upward and downward passage, and what is left is the static force there
(163-180 N on the shipped foot records).

Only the conditions the rig declares (rigs/canonical.py) are compared, and only those
present with a number (ingest refuses a numeric condition that is not a number).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.canonical import CONDITIONS, RIGS
from washlab.rigs.errors import RecordingError
from washlab.rigs.signals.cycles import Cycle

__all__ = ["CONDITION_TOL", "MEASURED_AS", "compare_declared", "check_declared",
           "fundamental_amplitude", "centre_force"]

# How far a measured condition may lie from the declared one, as a ratio either way:
# measured / declared within [1 / (1 + CONDITION_TOL), 1 + CONDITION_TOL]. A rig's
# controller misses its commanded stroke by a few percent at low frequency and by 10-20 %
# near its bandwidth or on a tapered test (an open-loop crank, a servo's gain roll-off);
# a foot's elastomer relaxes under its static load, moving the force at the stroke's
# centre by up to 10 % (the shipped foot records: 163-180 N on 180 N); the estimates
# themselves scatter by far less (the fundamental's amplitude by the noise over the
# square root of the samples averaged). 30 % takes all of this in with room, and still
# refuses what is a data error, not a rig's inaccuracy: a factor of 2 (a peak-to-peak
# stroke declared as the amplitude), a unit slip (inches for mm: 25.4) and a flipped byte
# (factors of thousands and more).
CONDITION_TOL = 0.30

# what each condition is measured as (named in the provenance and in a refusal)
MEASURED_AS: dict[str, str] = {
    "excitation_frequency": "the refined frequency of the steady part",
    "excitation_amplitude": "the amplitude of the averaged displacement's fundamental",
    "preload": "the averaged force at the centre of the stroke, at phases 0 and 1/2",
}


def fundamental_amplitude(cycle: Cycle) -> float:
    """Amplitude of the fundamental of the averaged displacement (m; the bushing's rad):
    the first Fourier coefficient on the uniform phase grid."""
    z = cycle.displacement - cycle.displacement.mean()
    return float(2.0 * abs(np.mean(z * np.exp(-2j * np.pi * cycle.phase))))


def centre_force(cycle: Cycle) -> float:
    """The averaged force at the centre of the stroke (N): the mean of its values at phase
    0 and phase 1/2 (interpolated, periodic), where the displacement's fundamental crosses
    its mean upwards and downwards."""
    phase = np.append(cycle.phase, 1.0)
    force = np.append(cycle.force, cycle.force[0])
    return float(0.5 * (force[0] + np.interp(0.5, phase, force)))


_MEASURES = {
    "excitation_frequency": lambda cycle: float(cycle.frequency),
    "excitation_amplitude": fundamental_amplitude,
    "preload": centre_force,
}


def compare_declared(where: str | Path, condition: str, declared: float, measured: float,
                     tol: float = CONDITION_TOL) -> dict[str, Any]:
    """Compare one declared condition with its measured value; the record of the check
    (for the cycle's provenance), or a RecordingError naming the file `where`, the
    condition, both values and their unit, if measured / declared is not within
    [1 / (1 + tol), 1 + tol] (a value of zero or of the other sign is never within)."""
    unit = CONDITIONS.get(condition, "")
    ratio = measured / declared if declared != 0 else math.inf
    record = {"declared": float(declared), "measured": float(measured), "unit": unit,
              "measured_as": MEASURED_AS.get(condition, ""), "ratio": _finite(ratio)}
    if ratio > 0 and math.isfinite(ratio) and abs(math.log(ratio)) <= math.log1p(tol):
        return record
    factor = (f"{ratio:.4g} times the declared value" if math.isfinite(ratio) and ratio > 0
              else "of another sign or zero")
    raise RecordingError(
        where, f"the declared {condition}, {declared:.6g} {unit}, does not match the "
               f"measured {measured:.6g} {unit} ({record['measured_as']}): the measured "
               f"value is {factor}, beyond the factor of {1 + tol:.3g} either way that a "
               f"rig's tracking error and the estimate's scatter allow (CONDITION_TOL). The "
               f"declared value comes from the raw file's properties through the channel "
               f"map's [conditions]: check it there (a damaged file, a wrong unit, the "
               f"peak-to-peak stroke given as the amplitude) and ingest again; "
               f"docs/averaging.md, \"Declared conditions\"")


def check_declared(cycle: Cycle, where: str | Path) -> dict[str, dict[str, Any]]:
    """Compare every condition the cycle's rig declares and the signals measure; the
    records by condition (RecordingError at the first mismatch)."""
    declares = RIGS[cycle.rig].conditions if cycle.rig in RIGS else ()
    checked = {}
    for condition, measure in _MEASURES.items():
        declared = _number(cycle.conditions.get(condition)) if condition in declares else None
        if declared is not None:
            checked[condition] = compare_declared(where, condition, declared, measure(cycle))
    return checked


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
