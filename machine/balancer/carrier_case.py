"""The Section 5.2 balancer scenario on a carrier (`washlab.machine.balancer.carrier`).

`run_balancer_case` simulates the scenario in one of two formulations of the same mechanics:
"tree" (minimal coordinates, one Exudyn KinematicTree, `washlab.machine.balancer.tree`: the
default, for the sweeps) or "bodies" (rigid-body balls on revolute joints through
`attach_balancer`, which works the same on any carrier body, the full machine included:
`washlab.machine.balancer.bodies`). It returns a `washlab.machine.balancer.case.BalancerRun`.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.balancer.bodies import run_bodies_case
from washlab.machine.balancer.carrier import CarrierSpec
from washlab.machine.balancer.case import BalancerRun, BalancerScenario, resolve_case
from washlab.machine.balancer.spec import BalancerSpec
from washlab.machine.balancer.tree import run_tree_case
from washlab.machine.errors import MachineInputError

GRAVITY = np.array([0.0, 0.0, -9.81])
FORMULATIONS = {"tree": run_tree_case, "bodies": run_bodies_case}


def run_balancer_case(carrier: CarrierSpec, scenario: BalancerScenario,
                      balancer: BalancerSpec | None, *, c_b: float | None = None,
                      end_time: float | None = None, unbalance_offset: float | None = None,
                      unbalance_mass: float | None = None, gravity=GRAVITY,
                      formulation: str = "tree") -> BalancerRun:
    """Simulate the scenario; `balancer=None` runs without balancers.

    c_b overrides the balancer's C_B [N m s/rad]; end_time, unbalance_offset (m along global
    y from the drum centre) and unbalance_mass override the scenario's. formulation:
    "tree" (minimal coordinates; the default, for the sweeps) or "bodies" (rigid-body balls
    on revolute joints, `attach_balancer`, as on the machine); the two are the same
    mechanics (tests/machine/test_balancer_tree.py compares them).
    """
    balancer, case = resolve_case(scenario, balancer, c_b=c_b, end_time=end_time,
                                  unbalance_offset=unbalance_offset, unbalance_mass=unbalance_mass)
    if formulation not in FORMULATIONS:
        raise MachineInputError(f"unknown balancer formulation '{formulation}'; valid: {', '.join(FORMULATIONS)}")
    return FORMULATIONS[formulation](carrier, scenario, balancer, case, np.asarray(gravity, dtype=float))
