"""Muscle paths as functions of the joint angles (OpenSim's FunctionBasedPath idea).

Every muscle's musculotendon length is a polynomial L(x0, x1) of at most two joint angles
(the joints it spans), of order at most ``MAX_ORDER``; its moment arms are r_j = -dL/dq_j of
the same polynomial, so forces, torques and work agree by construction. The paper's pulleys
(constant moment arms) are the order-1 case: L = l_rest + sum_j r_j (theta_rest_j - q_j).

Coefficients follow OpenSim's ``MultivariatePolynomialFunction``: monomials x0^p0 x1^p1 with
p0 + p1 <= order, enumerated with p0 outermost and p1 ascending fastest ("ascending powers
starting from the last independent component"). A one-joint path has x0 = x1 = that joint and
only p0 = 0 terms. Here they are stored in one fixed layout for order 6 (28 slots, unused ones
zero): slot(p0, p1) = 7 p0 - p0 (p0 - 1) / 2 + p1. Angles are ours (radians, flexion and
dorsiflexion positive); ``from_opensim`` converts a fit made on OpenSim's coordinates.
"""

from __future__ import annotations

import numpy as np

MAX_ORDER = 6
NCOEF = (MAX_ORDER + 1) * (MAX_ORDER + 2) // 2


def slot(p0: int, p1: int) -> int:
    """Index of the monomial x0^p0 x1^p1 in the fixed order-6 layout."""
    return (MAX_ORDER + 1) * p0 - p0 * (p0 - 1) // 2 + p1


def monomials(order: int, dimension: int = 2) -> list[tuple[int, int]]:
    """(p0, p1) of OpenSim's coefficient order for a polynomial of ``dimension`` 1 or 2."""
    if dimension == 1:
        return [(0, p) for p in range(order + 1)]
    return [(p0, p1) for p0 in range(order + 1) for p1 in range(order + 1 - p0)]


def from_coefficients(coefficients, order: int, dimension: int) -> np.ndarray:
    """OpenSim-ordered coefficients -> the fixed layout (NCOEF,)."""
    terms = monomials(order, dimension)
    if len(coefficients) != len(terms):
        raise ValueError(
            f"{len(coefficients)} coefficients for order {order}, dimension {dimension}: expected {len(terms)}"
        )
    out = np.zeros(NCOEF)
    for c, (p0, p1) in zip(coefficients, terms):
        out[slot(p0, p1)] = c
    return out


def to_coefficients(layout, order: int, dimension: int) -> list[float]:
    """The fixed layout back to OpenSim's coefficient order."""
    return [float(layout[slot(p0, p1)]) for p0, p1 in monomials(order, dimension)]


def from_opensim(coefficients, order: int, dimension: int, signs) -> np.ndarray:
    """A polynomial of OpenSim coordinates x_k = signs[k] * q_k (e.g. -1 for hip/knee/ankle
    of Moco's squat model, whose flexion is negative) as a polynomial of our angles q."""
    layout = from_coefficients(coefficients, order, dimension)
    s0, s1 = (signs[0], signs[0]) if dimension == 1 else signs
    for p0 in range(order + 1):
        for p1 in range(order + 1 - p0):
            layout[slot(p0, p1)] *= s0**p0 * s1**p1
    return layout


def pulley(l_rest: float, moment_arm, rest_angle) -> tuple[np.ndarray, np.ndarray, int]:
    """The order-1 path of constant moment arms r_j (nonzero on the spanned joints).

    Returns (joints (2,), layout (NCOEF,), order 1)."""
    moment_arm = np.asarray(moment_arm, float)
    spanned = np.flatnonzero(moment_arm)
    if not 1 <= spanned.size <= 2:
        raise ValueError(f"a path spans one or two joints, got {spanned.size}")
    layout = np.zeros(NCOEF)
    layout[slot(0, 0)] = l_rest + float(moment_arm @ np.asarray(rest_angle, float))
    if spanned.size == 1:
        joints = np.array([spanned[0], spanned[0]])
        layout[slot(0, 1)] = -moment_arm[spanned[0]]
    else:
        joints = np.array(spanned)
        layout[slot(1, 0)] = -moment_arm[spanned[0]]
        layout[slot(0, 1)] = -moment_arm[spanned[1]]
    return joints, layout, 1


def square(layout) -> np.ndarray:
    """The fixed layout (..., NCOEF) as the kernels' square one (..., 49): entry 7 p0 + p1
    holds the coefficient of x0^p0 x1^p1, zero where p0 + p1 > 6."""
    layout = np.asarray(layout, dtype=np.float64)
    out = np.zeros(layout.shape[:-1] + ((MAX_ORDER + 1) ** 2,))
    for p0 in range(MAX_ORDER + 1):
        for p1 in range(MAX_ORDER + 1 - p0):
            out[..., (MAX_ORDER + 1) * p0 + p1] = layout[..., slot(p0, p1)]
    return out


def evaluate(joints, layout, q):
    """Length L [m] (nbatch, nmuscle) and moment arms r = -dL/dq [m] (nbatch, nmuscle, 4) of
    every muscle at angles q (nbatch, 4): the sum of c x0^p0 x1^p1 over the square layout as
    power tables (float64; the kernels evaluate the same polynomials by Horner's rule). Slots
    above a muscle's order are zero by construction of the layout, so the order is not needed."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    joints = np.asarray(joints)
    nb, nm = q.shape[0], joints.shape[0]
    n = MAX_ORDER + 1
    coef = square(layout).reshape(nm, n, n)  # [muscle, p0, p1]

    def table(x):  # angles (nb, nm) -> powers x^0 .. x^(n-1), (nm, nb, n)
        out = np.empty((nm, nb, n))
        out[..., 0] = 1.0
        for p in range(1, n):
            np.multiply(out[..., p - 1], x.T, out=out[..., p])
        return out

    x0, x1 = table(q[:, joints[:, 0]]), table(q[:, joints[:, 1]])
    powers = np.arange(1, n, dtype=np.float64)
    inner = np.matmul(x0, coef)  # sum over p0 of x0^p0 coef[p0, p1]: (nm, nb, n)
    length = np.einsum("mbp,mbp->bm", inner, x1)
    d0 = np.einsum("mbp,mbp->bm", np.matmul(x0[..., :-1] * powers, coef[:, 1:, :]), x1)
    d1 = np.einsum("mbp,mbp->bm", inner[..., 1:] * powers, x1[..., :-1])
    arm = np.zeros((nb, nm, 4))
    muscle = np.arange(nm)
    arm[:, muscle, joints[:, 0]] -= d0
    arm[:, muscle, joints[:, 1]] -= d1  # a one-joint path: x0 and x1 are the same joint
    return length, arm
