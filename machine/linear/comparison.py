"""Several machines' standstill modes side by side, against Appendix A (`washlab eigen --compare`).

Per machine the undamped natural frequencies at standstill (washlab.machine.linear.linearise),
their ratio to Appendix A's and each mode's shape (its two largest shares of tub and
housing motion, as `washlab eigen` labels them), the RMS log-mismatch of the suspension
(1-6) and housing (7-12) modes and the largest frequency error.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.linear.linearise import APPENDIX_A_HZ, linearise, mismatch, mode_label, undamped_modes


def machine_modes(spec) -> dict:
    """One machine's standstill modes against Appendix A."""
    lin = linearise(spec, damping=False)
    f, Phi = undamped_modes(lin)
    m = mismatch(f)
    return {"machine": spec.name, "f_hz": f.tolist(),
            "ratio": (np.asarray(f)[:len(APPENDIX_A_HZ)] / np.asarray(APPENDIX_A_HZ)).tolist(),
            "shapes": [mode_label(lin, Phi[:, i]) for i in range(len(f))],
            "rms_suspension": float(np.sqrt(np.mean(m[:6] ** 2))),
            "rms_housing": float(np.sqrt(np.mean(m[6:] ** 2))),
            "max_error": float(np.max(np.abs(np.expm1(m))))}


def compare_machines(specs) -> dict:
    """The machines' standstill modes side by side (in the order given), with Appendix A."""
    rows = [machine_modes(s) for s in specs]
    names = [r["machine"] for r in rows]
    if len(set(names)) != len(names):
        names = [f"{n} ({i + 1})" for i, n in enumerate(names)]
        for r, n in zip(rows, names):
            r["machine"] = n
    return {"machines": names, "appendix_a_hz": list(APPENDIX_A_HZ), "rows": rows}
