"""The `ops` namespaces the force laws are written over, so that each law is written once.

A law's body uses only the operations of an `ops` namespace (and + - * / and comparisons),
never numpy directly, and takes it as the keyword `ops`:

- `NUMPY` (every law's default): vectorised over arrays, what fitting, the virtual lab and
  the machine's batch path call;
- `FLOAT`: plain Python floats and the `math` module, for scalar evaluation where numpy's
  per-call overhead counts (a Newton loop per solver residual, the native path's
  once-per-step work);
- Exudyn's symbolic expressions (`washlab.machine.native.laws.symbolic_ops`), from which
  Exudyn compiles the machine's connectors to C++. components/ does not import Exudyn: that
  namespace lives in machine/native/.

Each namespace offers the same names:

    array(x)          x as the namespace's number type (numpy: a float array)
    max(a, b), min(a, b)                      element-wise
    ite(cond, a, b)   a where cond holds, else b (both are evaluated)
    sign, abs, cos, sin, exp, atan, sqrt      element-wise
    pi

>>> ops_names = ("array", "max", "min", "ite", "sign", "abs", "cos", "sin", "exp", "atan",
...              "sqrt", "pi")
>>> all(hasattr(NUMPY, n) and hasattr(FLOAT, n) for n in ops_names)
True
>>> float(NUMPY.ite(NUMPY.array(2.0) > 1.0, 3.0, 4.0)), FLOAT.ite(2.0 > 1.0, 3.0, 4.0)
(3.0, 3.0)
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np


def _float_array(x):
    return np.asarray(x, dtype=float)


def _float_ite(cond, a, b):
    return a if cond else b


def _float_sign(x):
    # zero (and NaN) map to themselves, as numpy's sign does
    return 1.0 if x > 0 else (-1.0 if x < 0 else x)


NUMPY = SimpleNamespace(array=_float_array, max=np.maximum, min=np.minimum, ite=np.where,
                        sign=np.sign, abs=np.abs, cos=np.cos, sin=np.sin, exp=np.exp,
                        atan=np.arctan, sqrt=np.sqrt, pi=np.pi)

FLOAT = SimpleNamespace(array=float, max=max, min=min, ite=_float_ite, sign=_float_sign,
                        abs=abs, cos=math.cos, sin=math.sin, exp=math.exp, atan=math.atan,
                        sqrt=math.sqrt, pi=math.pi)
