"""The excitation's fundamental in a periodically excited recording: its frequency from the
spectrum, its fit in consecutive period blocks, and the refined period.

Working on the displacement (the kinematic excitation), for the steady-state detection
(rigs/signals/steady.py):

1. A coarse frequency: the strongest spectral line of the displacement within
   `DECLARED_SEARCH` of the declared excitation frequency, or anywhere if none is declared.
2. Block fits: in consecutive one-period blocks, least squares of displacement and force
   on [1, t, cos wt, sin wt]. The offset and linear terms make amplitude and phase immune
   to offset and drift; blocks hold a non-integer number of samples without harm.
3. The period: phases of the fundamental in blocks of the current period estimate are
   regressed on time over a steady window; the slope corrects the frequency, repeated
   until it no longer moves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from washlab.rigs.errors import SteadyStateError

# The declared excitation frequency may be off (a nominal value on the rig's dial); the
# spectral line is searched within this relative band around it.
DECLARED_SEARCH = 0.10
# A spectral line counts as the excitation only if it stands this far above the median
# spectral level (white noise alone gives a few times the median).
PEAK_PROMINENCE = 20.0


@dataclass
class Blocks:
    """Least-squares fits of the fundamental in consecutive one-period blocks."""

    frequency: float          # the frequency the blocks were cut and fitted at, Hz
    edges: np.ndarray         # (K+1,) block boundaries, s
    amp_x: np.ndarray         # (K,) displacement fundamental amplitude
    amp_f: np.ndarray         # (K,) force fundamental amplitude
    phase: np.ndarray         # (K,) unwrapped phase psi of x ~ A sin(w t + psi), rad
    local_frequency: np.ndarray   # (K,) f + d psi / dt / 2 pi, Hz
    unit_sigma: np.ndarray    # (K,) std of a fitted cos/sin coefficient per unit sample noise

    @property
    def mid(self) -> np.ndarray:
        return 0.5 * (self.edges[:-1] + self.edges[1:])


def coarse_frequency(t: np.ndarray, x: np.ndarray, declared: float | None) -> float:
    """The displacement's strongest spectral line (near `declared` if given), Hz."""
    n = x.size
    duration = n * (t[1] - t[0])
    rate = 1.0 / (t[1] - t[0])
    u = (t - t[0]) / duration
    y = x - np.polyval(np.polyfit(u, x, 2), u)
    nfft = 1 << int(np.ceil(np.log2(4 * n)))
    spec = np.abs(np.fft.rfft(y * np.hanning(n), nfft))
    freqs = np.fft.rfftfreq(nfft, 1.0 / rate)
    if declared is not None:
        lo, hi = declared * (1 - DECLARED_SEARCH), declared * (1 + DECLARED_SEARCH)
    else:
        lo, hi = 2.0 / duration, 0.45 * rate
    band = np.flatnonzero((freqs >= lo) & (freqs <= hi))
    if band.size < 3:
        raise SteadyStateError(f"the recording ({duration:.3g} s at {rate:.6g} Hz) cannot "
                               f"resolve a periodic excitation between {lo:.4g} and {hi:.4g} Hz")
    i = band[np.argmax(spec[band])]
    floor = np.median(spec[1:])
    # in a clean record a sidelobe of the true line stands out from the median too: the
    # line found near a declared frequency must also not be dwarfed by one elsewhere
    dwarfed = declared is not None and spec[1:].max() > PEAK_PROMINENCE * spec[i]
    if spec[i] < PEAK_PROMINENCE * floor or dwarfed:
        where = (f"within {DECLARED_SEARCH:.0%} of the declared excitation frequency "
                 f"{declared:.6g} Hz" if declared is not None else "anywhere")
        strongest = freqs[1 + np.argmax(spec[1:])]
        raise SteadyStateError(f"no periodic excitation found in the displacement {where} "
                               f"(strongest component at {strongest:.4g} Hz)")
    if 0 < i < spec.size - 1:       # parabolic interpolation of the log spectrum
        a, b, c = np.log(spec[i - 1:i + 2] + 1e-300)
        den = a - 2 * b + c
        shift = 0.5 * (a - c) / den if den < 0 else 0.0
        return float(freqs[i] + shift * (freqs[1] - freqs[0]))
    return float(freqs[i])


def fit_blocks(t: np.ndarray, x: np.ndarray, force: np.ndarray, frequency: float,
               start: float, stop: float, span: float = 1.0) -> Blocks:
    """Fit the fundamental at `frequency` in consecutive blocks of `span` periods."""
    period = 1.0 / frequency
    rate = 1.0 / (t[1] - t[0])
    n_blocks = int(np.floor((stop - start) * frequency / span + 1e-9))
    if n_blocks < 1:
        raise SteadyStateError(f"less than one period ({period:.4g} s) of data")
    edges = start + np.arange(n_blocks + 1) * (span * period)
    idx = np.clip(np.ceil((edges - t[0]) * rate - 1e-9).astype(np.int64), 0, t.size)
    if np.any(np.diff(idx) < 4):
        raise SteadyStateError("blocks too short for a fit")
    sl = slice(idx[0], idx[-1])
    ts, xs, fs = t[sl], x[sl], force[sl]
    block = np.repeat(np.arange(n_blocks), np.diff(idx))
    starts = idx[:-1] - idx[0]
    w = 2 * np.pi * frequency
    mid = 0.5 * (edges[:-1] + edges[1:])
    basis = np.stack([np.ones_like(ts), (ts - mid[block]) * (frequency / span),
                      np.cos(w * ts), np.sin(w * ts)])
    gram = np.empty((n_blocks, 4, 4))
    for i in range(4):
        for j in range(i, 4):
            gram[:, i, j] = gram[:, j, i] = np.add.reduceat(basis[i] * basis[j], starts)
    rhs = np.stack([np.add.reduceat(basis * y, starts, axis=1).T for y in (xs, fs)], axis=-1)
    coef = np.linalg.solve(gram, rhs)                 # (K, 4, 2)
    inverse = np.linalg.inv(gram)                     # coefficient covariance / noise^2
    unit_sigma = np.sqrt(0.5 * (inverse[:, 2, 2] + inverse[:, 3, 3]))
    amp = np.hypot(coef[:, 2, :], coef[:, 3, :])
    phase = np.unwrap(np.arctan2(coef[:, 2, 0], coef[:, 3, 0]))
    if n_blocks > 1:
        local = frequency + np.gradient(phase, mid) / (2 * np.pi)
    else:
        local = np.full(1, frequency)
    return Blocks(frequency, edges, amp[:, 0], amp[:, 1], phase, local, unit_sigma)


def refine_frequency(t, x, force, frequency: float, start: float, stop: float,
                     max_iter: int = 6) -> tuple[float, float, float]:
    """Regress block phases on time over [start, stop]; returns (f, stderr, t_ref)."""
    stderr = 0.0
    for _ in range(max_iter):
        blocks = fit_blocks(t, x, force, frequency, start, stop)
        mid, phase = blocks.mid, blocks.phase
        tc = mid.mean()
        if mid.size >= 2:
            slope, icept = np.polyfit(mid - tc, phase, 1)
        else:
            slope, icept = 0.0, float(phase[0])
        if mid.size >= 3:
            resid = phase - (icept + slope * (mid - tc))
            s2 = resid @ resid / (mid.size - 2)
            stderr = float(np.sqrt(s2 / np.sum((mid - tc) ** 2)) / (2 * np.pi))
        step = slope / (2 * np.pi)
        frequency = frequency + step
        if abs(step) < 1e-10 * frequency:
            break
    # x ~ A sin(w_old t + icept + slope (t - tc)) = A sin(w t + icept - slope tc) with the
    # slope absorbed into the new w: upward zero crossings at t_ref + n / frequency
    w = 2 * np.pi * frequency
    t_ref = (slope * tc - icept) / w
    return frequency, stderr, float(t_ref)
