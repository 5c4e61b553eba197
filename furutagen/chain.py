"""Generic symbolic derivation of a serial revolute chain from a URDF.

Works for any serial chain of revolute (or continuous, treated as one angle) joints with
arbitrary axes and origins (``xyz``/``rpy``), fixed joints merged into their parent body, and
link inertials with an origin, ``rpy``, mass and the full tensor including products. Produces
the same `Dynamics` as the hand derivation, symbolic in q and dq with numeric parameters.

Method: for each body, the COM position ``p(q)`` and the world angular-velocity Jacobian
(the world axes of the joints before it) give
``M = sum_b m_b Jv_b^T Jv_b + Jw_b^T R_b I_b R_b^T Jw_b``; ``U = sum_b m_b g z_b``; C from the
Christoffel symbols of M. The world frame is the root link's frame, gravity along its -z.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from . import symbols as S
from .dynamics import Dynamics, assert_positive_definite, christoffel_C, seed_factorization
from .urdf import MOVABLE, Inertial, Robot


def _num(x: float):
    return sp.Float(repr(float(x)), 17) if x != int(x) else sp.Integer(int(x))


def _rot_rpy(rpy):
    """URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll), numeric."""
    r, p, y = (sp.Float(v, 17) for v in rpy)
    cr, sr, cp, sp_, cy, sy = sp.cos(r), sp.sin(r), sp.cos(p), sp.sin(p), sp.cos(y), sp.sin(y)
    Rx = sp.Matrix([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = sp.Matrix([[cp, 0, sp_], [0, 1, 0], [-sp_, 0, cp]])
    Rz = sp.Matrix([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return (Rz * Ry * Rx).applyfunc(lambda e: _clean(sp.N(e, 17)))


def _clean(e):
    """Drop round-off zeros (cos(pi/2) = 6e-17) that would only bloat the expressions."""
    return sp.Integer(0) if e.is_Number and abs(e) < 1e-15 else e


def _axis_angle(axis, angle):
    """Rodrigues' rotation about the unit ``axis`` by the symbol ``angle``."""
    k = sp.Matrix([_num(a) for a in axis])
    K = sp.Matrix([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return sp.eye(3) + sp.sin(angle) * K + (1 - sp.cos(angle)) * K * K


@dataclass
class _Body:
    mass: float
    com: sp.Matrix       # in the body frame
    inertia: sp.Matrix   # about the COM, in the body frame


def _tensor(i: Inertial) -> sp.Matrix:
    ixx, ixy, ixz, iyy, iyz, izz = (_num(v) for v in i.inertia)
    return sp.Matrix([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _merge(bodies: list[tuple[float, sp.Matrix, sp.Matrix]]) -> _Body:
    """Combine (mass, com, inertia-about-com) expressed in one frame into one rigid body."""
    mass = sum(m for m, _, _ in bodies)
    if mass <= 0:
        return _Body(0.0, sp.zeros(3, 1), sp.zeros(3, 3))
    com = sum((m * c for m, c, _ in bodies), sp.zeros(3, 1)) / mass
    inertia = sp.zeros(3, 3)
    for m, c, I in bodies:
        d = c - com
        inertia += I + m * ((d.T * d)[0] * sp.eye(3) - d * d.T)  # parallel-axis theorem
    return _Body(mass, com, inertia)


def _bodies(robot: Robot):
    """Movable joints with their (origin R, origin p) and the merged body each one moves."""
    out = []
    # Accumulated fixed transform from the current body frame to the next joint's parent frame.
    R_acc, p_acc = sp.eye(3), sp.zeros(3, 1)
    parts: list = []
    for joint in robot.joints:
        R_o, p_o = _rot_rpy(joint.rpy), sp.Matrix([_num(v) for v in joint.xyz])
        R_child, p_child = R_acc * R_o, R_acc * p_o + p_acc
        if joint.type in MOVABLE:
            parts = []
            out.append([joint, (R_child, p_child), parts])
            R_acc, p_acc = sp.eye(3), sp.zeros(3, 1)
            frame_R, frame_p = sp.eye(3), sp.zeros(3, 1)
        else:  # fixed: the child link rides on the current body
            R_acc, p_acc = R_child, p_child
            frame_R, frame_p = R_child, p_child
        inertial = robot.inertials.get(joint.child)
        if inertial is not None and out:
            R_i = frame_R * _rot_rpy(inertial.rpy)
            com = frame_R * sp.Matrix([_num(v) for v in inertial.xyz]) + frame_p
            parts.append((_num(inertial.mass), com, R_i * _tensor(inertial) * R_i.T))
    return [(joint, origin, _merge(parts)) for joint, origin, parts in out]


def dynamics_from_urdf(robot: Robot, g: float = 9.81, params=None, check_mass: bool = True) -> Dynamics:
    """Derive ``Dynamics`` of the chain in ``robot`` (see `furutagen.urdf.parse_urdf`).

    Parameters
    ----------
    robot : Robot
        Serial chain; its n movable joints become ``q = (theta0, ..., theta{n-1})``, rad,
        in chain order from the root.
    g : float
        Gravity, m/s^2, along the root frame's -z.
    params : Params, optional
        Attached to the result for bookkeeping (the expressions are already numeric).

    Returns
    -------
    Dynamics
        ``M`` (n, n), ``C`` Christoffel, ``G`` (n, 1), ``D`` the URDF joint damping,
        ``B = (1, 0, ...)``: the first joint is actuated.
    """
    chain = _bodies(robot)
    n = len(chain)
    q, dq, _ = S.coordinate_symbols(n)
    R, p = sp.eye(3), sp.zeros(3, 1)
    axes, M, U = [], sp.zeros(n, n), sp.Integer(0)
    gravity = _num(g)
    for k, (joint, (R_o, p_o), body) in enumerate(chain):
        p = R * p_o + p
        R = R * R_o
        axes.append(R * sp.Matrix([_num(a) for a in joint.axis]))  # world axis of joint k
        R = R * _axis_angle(joint.axis, q[k])
        if body.mass == 0:
            continue
        com = (R * body.com + p).applyfunc(sp.expand)
        Jv = com.jacobian(q)
        Jw = sp.Matrix.hstack(*axes, *[sp.zeros(3, 1)] * (n - k - 1))
        I_world = R * body.inertia * R.T
        M += body.mass * Jv.T * Jv + Jw.T * I_world * Jw
        U += body.mass * gravity * com[2]
    M = M.applyfunc(lambda e: sp.expand(sp.expand_trig(e)))
    M = (M + M.T) / 2
    G = sp.Matrix([sp.expand(U.diff(qi)) for qi in q])
    C = christoffel_C(M, q, dq, simplify=sp.expand)
    C_seed = seed_factorization(C * sp.Matrix(dq), dq)
    v = sp.Matrix(dq)
    T = sp.expand((v.T * M * v)[0] / 2)
    D = sp.ImmutableMatrix(sp.diag(*[_num(j.damping) for j, _, _ in chain]))
    B = sp.ImmutableMatrix([1] + [0] * (n - 1))
    dyn = Dynamics(f"urdf:{robot.name}", q, dq, sp.ImmutableMatrix(M), C, C_seed,
                   sp.ImmutableMatrix(G), D, B, T, sp.expand(U), params)
    if check_mass:
        assert_positive_definite(dyn)
    return dyn
