"""Recursive Newton-Euler inverse dynamics against Pinocchio (numeric oracle) and physics."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.skeleton import evaluate_expression
from wildmotion.skeleton.dynamics import (
    centre_of_mass,
    dynamics_functions,
    inverse_dynamics,
    mass_matrix,
    total_mass,
)
from wildmotion.skeleton.kinematics import foot_positions, kinematic_functions, marker_positions

pin = pytest.importorskip("pinocchio")

SUBJECTS = ["jules", "phantom", "arabia", "shiraz", "acinoset"]
N_STATES = 20
G = 9.81


@pytest.fixture(scope="module")
def skeleton():
    return load_skeleton("cheetah")


def _anchor(link, length, anchor):
    """Anchor point in the link's own frame (the base frame sits at its centre)."""
    align = np.asarray(link.alignment)
    shift = {"top": 0.0, "com": 0.5, "bottom": 1.0}[anchor]
    if link.parent is None:
        shift -= 0.5
    return shift * length * align


def _local_point(link, length, radius, anchor, offset):
    names = {"length": length, "radius": radius}
    return _anchor(link, length, anchor) + [evaluate_expression(o, names) for o in offset]


def pin_model(skeleton, params):
    """The same tree in Pinocchio: base as PX PY PZ RZ RY RX, ball/universal as revolute chains.

    Returns the model and, per link, the id of its last joint (which carries the link's body).
    """
    prismatic = {"x": pin.JointModelPX, "y": pin.JointModelPY, "z": pin.JointModelPZ}
    revolute = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}
    model = pin.Model()
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    body_joint: list[int] = []
    for i, link in enumerate(skeleton.links):
        length, mass, radius = params.length[i], params.mass[i], params.radius[i]
        models = []
        if link.parent is None:
            jid, placement = 0, pin.SE3.Identity()
            models += [prismatic[a]() for a in "xyz"]
        else:
            p = index[link.parent]
            parent = skeleton.links[p]
            jid = body_joint[p]
            top = _local_point(
                parent, params.length[p], params.radius[p], link.attach.anchor, link.attach.offset
            )
            placement = pin.SE3(np.eye(3), top)
        models += [revolute[a]() for a in link.joint.axes]
        for k, jm in enumerate(models):
            jid = model.addJoint(jid, jm, placement, f"{link.name}_{k}")
            placement = pin.SE3.Identity()
        axis = int(np.argmax(np.abs(link.alignment)))
        moments = np.full(3, mass * (3 * radius**2 + length**2) / 12)
        moments[axis] = mass * radius**2 / 2
        com = _anchor(link, length, "com")
        model.appendBodyToJoint(jid, pin.Inertia(mass, com, np.diag(moments)), pin.SE3.Identity())
        body_joint.append(jid)
    model.gravity.linear = np.array([0.0, 0.0, -G])
    return model, body_joint


def random_states(skeleton, rng, n):
    lower, upper = skeleton.lower.copy(), skeleton.upper.copy()
    lower[:3], upper[:3] = -2.0, 2.0
    lower[np.isinf(lower)], upper[np.isinf(upper)] = -np.pi, np.pi
    q = rng.uniform(lower, upper, (n, skeleton.n_dof))
    qd = rng.uniform(-10, 10, (n, skeleton.n_dof)) * rng.uniform(0.1, 1, (n, 1))
    qdd = rng.uniform(-10, 10, (n, skeleton.n_dof)) * rng.uniform(0.1, 1, (n, 1))
    forces = rng.normal(0, 50, (n, 3, len(skeleton.feet)))
    return q, qd, qdd, forces


def _close(ours, ref, rtol):
    scale = max(1.0, float(np.max(np.abs(ref))))
    err = float(np.max(np.abs(np.asarray(ours) - ref))) / scale
    assert err < rtol, err
    return err


@pytest.mark.parametrize("subject", SUBJECTS)
def test_pinocchio_model_reproduces_kinematics(skeleton, subject):
    params = skeleton.parameters(subject)
    model, body_joint = pin_model(skeleton, params)
    data = model.createData()
    assert model.nq == model.nv == skeleton.n_dof
    assert [model.idx_qs[j] for j in range(1, model.njoints)] == list(range(skeleton.n_dof))
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    q_all = random_states(skeleton, np.random.default_rng(1), 5)[0]
    markers = marker_positions(skeleton, q_all, params)
    feet = foot_positions(skeleton, q_all, params)
    for q, mk, ft in zip(q_all, markers, feet, strict=True):
        pin.forwardKinematics(model, data, q)
        for item, ref in [
            *zip(skeleton.markers, mk, strict=True),
            *zip(skeleton.feet, ft, strict=True),
        ]:
            i = index[item.link]
            local = _local_point(
                skeleton.links[i],
                params.length[i],
                params.radius[i],
                item.anchor,
                getattr(item, "offset", (0, 0, 0)),
            )
            np.testing.assert_allclose(data.oMi[body_joint[i]].act(local), ref, atol=1e-12)
        com = centre_of_mass(skeleton, q, params.length, params.mass, params.radius)
        np.testing.assert_allclose(com, pin.centerOfMass(model, data, q), atol=1e-12)
    assert total_mass(params.mass) == pytest.approx(pin.computeTotalMass(model))


@pytest.mark.parametrize("subject", SUBJECTS)
def test_matches_pinocchio_rnea(skeleton, subject):
    params = skeleton.parameters(subject)
    dims = (params.length, params.mass, params.radius)
    model, body_joint = pin_model(skeleton, params)
    data = model.createData()
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    q_all, qd_all, qdd_all, f_all = random_states(skeleton, np.random.default_rng(2), N_STATES)
    tau_free = inverse_dynamics(skeleton, q_all, qd_all, qdd_all, *dims)
    tau_feet = inverse_dynamics(skeleton, q_all, qd_all, qdd_all, *dims, f_all)
    feet = foot_positions(skeleton, q_all, params)
    zero, eye = np.zeros(skeleton.n_dof), np.eye(skeleton.n_dof)
    errors = []
    for k, (q, qd, qdd, forces) in enumerate(zip(q_all, qd_all, qdd_all, f_all, strict=True)):
        errors.append(_close(tau_free[k], pin.rnea(model, data, q, qd, qdd), 1e-9))
        fext = [pin.Force.Zero() for _ in range(model.njoints)]
        pin.forwardKinematics(model, data, q)
        for j, foot in enumerate(skeleton.feet):
            jid = body_joint[index[foot.link]]
            placement = data.oMi[jid]
            local_f = placement.rotation.T @ forces[:, j]
            local_p = placement.actInv(feet[k, j])
            fext[jid] += pin.Force(local_f, np.cross(local_p, local_f))
        errors.append(_close(tau_feet[k], pin.rnea(model, data, q, qd, qdd, fext), 1e-9))
        # M column by column from rnea: pin.crba assumes depth-first joint order, ours is not.
        h0 = pin.rnea(model, data, q, zero, zero)
        m_ref = np.column_stack([pin.rnea(model, data, q, zero, e) - h0 for e in eye])
        errors.append(_close(mass_matrix(skeleton, q, *dims), m_ref, 1e-9))
        bias = np.asarray(dynamics_functions(skeleton).bias(q, qd, *dims)).ravel()
        errors.append(_close(bias, pin.nonLinearEffects(model, data, q, qd), 1e-9))
    print(f"{subject}: max relative error vs pinocchio {max(errors):.2e}")


def test_foot_forces_match_kinematic_jacobian(skeleton):
    params = skeleton.parameters("jules")
    dims = (params.length, params.mass, params.radius)
    q_sym = ca.SX.sym("q", skeleton.n_dof)
    feet = kinematic_functions(skeleton).feet(q_sym, params.length, params.radius)
    jac = ca.Function("jacobian", [q_sym], [ca.jacobian(ca.vec(feet), q_sym)])
    q_all, qd_all, qdd_all, f_all = random_states(skeleton, np.random.default_rng(3), N_STATES)
    delta = inverse_dynamics(skeleton, q_all, qd_all, qdd_all, *dims, f_all) - inverse_dynamics(
        skeleton, q_all, qd_all, qdd_all, *dims
    )
    for q, forces, d in zip(q_all, f_all, delta, strict=True):
        ref = -np.asarray(jac(q)).T @ forces.T.ravel()
        _close(d, ref, 1e-10)


def test_jacobian_matches_finite_differences(skeleton):
    params = skeleton.parameters("acinoset")
    fn = dynamics_functions(skeleton).inverse_dynamics
    n = skeleton.n_dof
    x = ca.SX.sym("x", 3 * n)
    dims = [ca.DM(v) for v in (params.length, params.mass, params.radius)]
    f_sym = ca.SX.sym("f", 3, len(skeleton.feet))
    tau = fn(x[:n], x[n : 2 * n], x[2 * n :], *dims, f_sym)
    tau_fn = ca.Function("tau", [x, f_sym], [tau])
    jac_fn = ca.Function("jacobian", [x, f_sym], [ca.jacobian(tau, x)])
    q_all, qd_all, qdd_all, f_all = random_states(skeleton, np.random.default_rng(4), 3)
    h = 1e-6
    for state, forces in zip(np.hstack([q_all, qd_all, qdd_all]), f_all, strict=True):
        jac = np.asarray(jac_fn(state, forces))
        fd = np.empty_like(jac)
        for i in range(3 * n):
            step = np.zeros(3 * n)
            step[i] = h
            plus, minus = tau_fn(state + step, forces), tau_fn(state - step, forces)
            fd[:, i] = np.asarray(plus - minus).ravel() / (2 * h)
        _close(jac, fd, 1e-6)


def test_static_pose_carries_the_weight(skeleton):
    params = skeleton.parameters("jules")
    dims = (params.length, params.mass, params.radius)
    weight = params.total_mass * G
    rng = np.random.default_rng(5)
    q_all = random_states(skeleton, rng, 5)[0]
    zero = np.zeros_like(q_all)
    tau = inverse_dynamics(skeleton, q_all, zero, zero, *dims)
    np.testing.assert_allclose(tau[:, :3], np.tile([0.0, 0.0, weight], (5, 1)), atol=1e-10)
    np.testing.assert_allclose(tau[:, 3], 0.0, atol=1e-10)  # no yaw moment from gravity
    n_feet = len(skeleton.feet)
    support = np.zeros((5, 3, n_feet))
    support[:, 2, :] = weight / n_feet
    tau = inverse_dynamics(skeleton, q_all, zero, zero, *dims, support)
    np.testing.assert_allclose(tau[:, :4], 0.0, atol=1e-9)


def test_symbolic_inputs(skeleton):
    params = skeleton.parameters("phantom")
    n, n_links = skeleton.n_dof, len(skeleton.links)
    q, qd, qdd = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
    length, mass, radius = (ca.SX.sym(s, n_links) for s in ("length", "mass", "radius"))
    forces = ca.SX.sym("f", 3, len(skeleton.feet))
    tau = inverse_dynamics(skeleton, q, qd, qdd, length, mass, radius, forces)
    assert isinstance(tau, ca.SX) and tau.shape == (n, 1)
    fn = ca.Function("tau", [q, qd, qdd, length, mass, radius, forces], [tau])
    q_all, qd_all, qdd_all, f_all = random_states(skeleton, np.random.default_rng(6), 2)
    dims = (params.length, params.mass, params.radius)
    for state in zip(q_all, qd_all, qdd_all, f_all, strict=True):
        ref = inverse_dynamics(skeleton, *state[:3], *dims, state[3])
        assert ref.shape == (n,)
        np.testing.assert_allclose(np.asarray(fn(*state[:3], *dims, state[3])).ravel(), ref)
    q_mx = ca.MX.sym("q", n)
    tau_mx = inverse_dynamics(skeleton, q_mx, np.zeros(n), np.zeros(n), *dims)
    assert isinstance(tau_mx, ca.MX)
    assert isinstance(centre_of_mass(skeleton, q, length, mass, radius), ca.SX)
    assert float(total_mass(ca.DM(params.mass))) == pytest.approx(params.total_mass)
