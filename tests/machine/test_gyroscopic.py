"""Gyroscopic terms of the spinning parts against an analytic spinning rotor.

A rigid rotor (transverse moment I_t, polar moment I_p) spinning at omega on isotropic
tilting springs k whirls at w = sqrt(k / I_t + (I_p omega / 2 I_t)^2) +- I_p omega / (2 I_t)
(forward +, backward -)."""
import numpy as np
import pytest

from washlab.machine.parts.bodies import RigidPart
from washlab.machine.linear.linearise import Linear, natural_frequencies
from washlab.machine.parts.spinning import Rotor, SpinLoads, gyroscopic_matrix

I_T, I_P, K_TILT, OMEGA = 0.1, 0.15, 40.0, 20.0
E_SPIN = np.array([0.0, -1.0, 0.0])      # anticlockwise seen from the front


def analytic():
    a = I_P * OMEGA / (2.0 * I_T)
    root = np.sqrt(K_TILT / I_T + a * a)
    return (root - a) / (2 * np.pi), (root + a) / (2 * np.pi)     # backward, forward (Hz)


def test_gyroscopic_matrix_gives_the_whirl_frequencies():
    G = gyroscopic_matrix(I_P, E_SPIN, np.eye(3))[np.ix_([0, 2], [0, 2])]
    lin = Linear(M=np.eye(2) * I_T, K=np.eye(2) * K_TILT, D=np.zeros((2, 2)), G1=G, N=np.eye(2),
                 T=np.eye(2), axis=E_SPIN)
    f, zeta, _ = natural_frequencies(lin, rpm=OMEGA * 60 / (2 * np.pi))
    assert f == pytest.approx(analytic(), rel=1e-9)
    assert np.allclose(zeta, 0.0, atol=1e-9)
    assert np.allclose(G, -G.T)                      # gyroscopic: skew, no work


def test_spin_loads_make_a_rotor_whirl_at_the_analytic_frequencies():
    # time domain: the exact loads of washlab.machine.parts.spinning on a body that carries the
    # rotor's spin-averaged inertia, on tilting springs, kicked about x
    import exudyn as exu
    from exudyn.itemInterface import (LoadTorqueVector, MarkerBodyRigid, NodeRigidBodyRxyz,
                                      ObjectConnectorRigidBodySpringDamper, ObjectGround, ObjectRigidBody,
                                      SensorNode)

    rotor = Rotor(RigidPart("rotor", 1.0, np.zeros(3), np.diag([I_T, I_P, I_T])), E_SPIN, 1.0)
    loads = SpinLoads([rotor], None, np.zeros(3), [0.0, 0.0, 0.0],
                      lambda t: (OMEGA * t, OMEGA, 0.0))
    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    ground = mbs.AddObject(ObjectGround())
    J = rotor.merged.inertia
    node = mbs.AddNode(NodeRigidBodyRxyz(referenceCoordinates=[0.0] * 6,
                                         initialVelocities=[0.0, 0.0, 0.0, 0.05, 0.0, 0.0]))
    body = mbs.AddObject(ObjectRigidBody(physicsMass=1.0, nodeNumber=node,
                                         physicsInertia=[J[0, 0], J[1, 1], J[2, 2], 0.0, 0.0, 0.0]))
    mb = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body))
    mg = mbs.AddMarker(MarkerBodyRigid(bodyNumber=ground))
    mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
        markerNumbers=[mg, mb], stiffness=np.diag([1e6, 1e6, 1e6, K_TILT, 1e3, K_TILT]).tolist(),
        damping=np.zeros((6, 6)).tolist()))
    out = exu.OutputVariableType

    def torque(mbs_, t, v):
        A = mbs_.GetNodeOutput(node, out.RotationMatrix)
        return loads.loads(t, A, None, mbs_.GetNodeOutput(node, out.Acceleration),
                           mbs_.GetNodeOutput(node, out.AngularVelocity),
                           mbs_.GetNodeOutput(node, out.AngularAcceleration))[1]
    mbs.AddLoad(LoadTorqueVector(markerNumber=mb, bodyFixed=False, loadVectorUserFunction=torque))
    sens = mbs.AddSensor(SensorNode(nodeNumber=node, outputVariableType=out.Coordinates, storeInternal=True))
    mbs.Assemble()
    s = exu.SimulationSettings()
    s.timeIntegration.endTime = 20.0
    s.timeIntegration.numberOfSteps = 20000
    s.timeIntegration.generalizedAlpha.spectralRadius = 1.0
    s.timeIntegration.verboseMode = 0
    s.solutionSettings.writeSolutionToFile = False
    mbs.SolveDynamic(s)
    d = mbs.GetSensorStoredData(sens)
    t, z = d[:, 0], d[:, 4] + 1j * d[:, 6]            # tilt about x and z as one complex signal
    n = 16 * len(t)
    spec = np.abs(np.fft.fft(z * np.hanning(len(t)), n))
    freqs = np.fft.fftfreq(n, t[1] - t[0])
    pos, neg = freqs > 0, freqs < 0
    f_pos = freqs[pos][np.argmax(spec[pos])]
    f_neg = -freqs[neg][np.argmax(spec[neg])]
    assert sorted([f_pos, f_neg]) == pytest.approx(analytic(), rel=0.01)


def test_machine_gyroscopic_matrix_matches_the_loads_it_is_derived_for():
    # the fast formulation's exact spin loads, differentiated numerically with respect to
    # the velocities at constant spin, must give the derived G (drum and motor rotor)
    import exudyn as exu

    from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble
    from washlab.machine.assembly.equilibrium import solve_equilibrium
    from washlab.machine.linear.linearise import angular_momentum_per_speed, linearise

    from machine_helpers import paper_spec

    spec = paper_spec()
    w = 1000 * 2 * np.pi / 60
    lin = linearise(spec)
    ub = spec.bodies["unbalance"]
    r = np.hypot(ub.com[0] - spec.bodies["drum"].com[0], ub.com[2] - spec.bodies["drum"].com[2])
    H_all = angular_momentum_per_speed(spec)
    H_rotors = H_all - ub.mass * r * r
    # the drum's transverse moments differ (Table 4): that part turns with the drum and
    # averages out over a quarter turn, so average the numerical D at phi and phi + 90 deg
    D_full = 0.0
    for phi0 in (0.0, np.pi / 2):
        machine = assemble(spec, Spin(lambda t, p=phi0: (p + w * t, w, 0.0)),
                           AssemblyOptions(damping=False, unbalance="none"))
        solve_equilibrium(machine)
        machine.batch.update_tangents(0.0, threshold=0.0)
        s = exu.SimulationSettings()
        s.staticSolver.newton.numericalDifferentiation.doSystemWideDifferentiation = True
        M, K, D, C, N = machine.mbs.ComputeLinearizedSystem(
            s, projectIntoConstraintNullspace=True, returnConstraintJacobian=True,
            returnConstraintNullspace=True)
        N = np.asarray(N)
        D_full = D_full + 0.5 * (N.T @ np.asarray(D) @ N)   # full coordinates: bases may differ
    G_full = lin.N.T @ (lin.G1 * (H_rotors / H_all) * w) @ lin.N
    assert np.max(np.abs(D_full - G_full)) < 0.01 * np.max(np.abs(G_full))
