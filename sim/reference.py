"""Float64 NumPy reference of the simulator's equations (method.md sections 4-5).

This is the oracle the Warp kernels are tested against and the baseline of the benchmark.
Every function is vectorised over a leading batch axis. It is written independently of the
kernels: matrices are built explicitly here, element by element there.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from muscleplan.sim.types import (
    FLAG_BALANCE,
    FLAG_JOINT_LIMIT,
    FLAG_NONFINITE,
    JOINT_SIGN,
    NJOINT,
    SEAT_POINTS,
    SEAT_STICK_TIME,
    Model,
    RolloutResult,
    Trajectory,
)

_SIGN = np.asarray(JOINT_SIGN)
# S[k, j] = d phi_k / d q_j: a link turns with every joint at or below it.
_S = np.tril(np.ones((NJOINT, NJOINT))) * _SIGN[None, :]


# --- muscle curves (method.md section 4) ---------------------------------------------------


def force_length(l_ce, l_opt, width):
    """Active force-length Gaussian F_lce = exp(-((l_ce - l_ce0) / l_cesh)^2) [-]."""
    return np.exp(-(((l_ce - l_opt) / width) ** 2))


def max_velocity(a, f_lce, v_vm, v_er):
    """v_max(a, l_ce) = V_vm (1 - V_er (1 - a F_lce)) [m/s]."""
    return v_vm * (1.0 - v_er * (1.0 - a * f_lce))


def force_velocity(v, v_max, v_sh, v_shl, v_ml):
    """Piecewise Hill-Stroeve force-velocity F_vce(v) [-], v > 0 lengthening [m/s]."""
    v = np.asarray(v, dtype=np.float64)
    shortening = v_sh * (v_max + v) / (v_sh * v_max - v)
    lengthening = (v_sh * v_shl * v_max + v_ml * v) / (v_sh * v_shl * v_max + v)
    out = np.where(v > 0.0, lengthening, shortening)
    return np.where(v <= -v_max, 0.0, out)


def passive_force(l_ce, l_opt, pe_shape, pe_strain):
    """Parallel-elastic force / F_max: (exp(k eps / eps0) - 1) / (exp(k) - 1) for eps > 0."""
    strain = np.maximum(l_ce / l_opt - 1.0, 0.0)
    return (np.exp(pe_shape * strain / pe_strain) - 1.0) / (np.exp(pe_shape) - 1.0)


# DeGroote et al. (2016) curves as OpenSim's DeGrooteFregly2016Muscle evaluates them.
DGF_ACTIVE = (
    (0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465),
    (0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188),
    (0.1, 1.0, 0.353553390593274, 0.0),
)
"""(b1, b2, b3, b4) of the three Gaussian-like terms of the active force-length curve."""
DGF_VELOCITY = (-0.3211346127989808, -8.149, -0.374, 0.8825327733249912)
"""(d1, d2, d3, d4) of the force-velocity curve."""


def dgf_active_force_length(norm_length, width_scale=1.0):
    """DeGroote-Fregly active force-length multiplier of the normalised fibre length, the
    curve widened about its peak at 1 by ``width_scale``."""
    x = (np.asarray(norm_length, dtype=np.float64) - 1.0) / width_scale + 1.0
    return sum(b1 * np.exp(-0.5 * (x - b2) ** 2 / (b3 + b4 * x) ** 2) for b1, b2, b3, b4 in DGF_ACTIVE)


def dgf_force_velocity(norm_velocity):
    """DeGroote-Fregly force-velocity multiplier of v / v_max (v > 0 lengthening):
    d1 asinh(d2 v + d3) + d4."""
    d1, d2, d3, d4 = DGF_VELOCITY
    return d1 * np.arcsinh(d2 * np.asarray(norm_velocity, dtype=np.float64) + d3) + d4


def muscle_geometry(model: Model, q):
    """Musculotendon length L [m] (nbatch, nmuscle) and moment arms r = -dL/dq [m]
    (nbatch, nmuscle, 4) from each muscle's path polynomial (``sim.paths``)."""
    from muscleplan.sim import paths

    return paths.evaluate(model.path_joints, model.path_coef, q)


def muscle_state(model: Model, q, qd, geometry=None):
    """Muscle-tendon length l [m] and lengthening rate dl [m/s], shapes (nbatch, nmuscle);
    ``geometry``: ``muscle_geometry(model, q)`` when the caller has it already."""
    length, arm = muscle_geometry(model, q) if geometry is None else geometry
    rate = -np.einsum("bmj,bj->bm", arm, np.atleast_2d(qd))
    return length, rate


def fibre_state(model: Model, q, qd, geometry=None):
    """Rigid tendon: fibre length l_m [m], its lengthening rate [m/s] and cos(pennation)
    (nbatch, nmuscle). The fibre keeps its width l_opt sin(alpha_0); its projection along the
    tendon is L - l_tendon."""
    length, rate = muscle_state(model, q, qd, geometry)
    along = length - model.l_tendon
    width = model.l_opt * np.sin(model.pennation)
    fibre = np.sqrt(along**2 + width**2)
    cos_alpha = np.where(width > 0, along / fibre, 1.0)
    fibre = np.where(width > 0, fibre, along)
    return fibre, rate * cos_alpha, cos_alpha


def muscle_force(model: Model, q, qd, a, geometry=None):
    """Tendon force of each muscle [N], shape (nbatch, nmuscle): F_max (a f_L f_V + f_PE
    [+ beta v / v_max]) cos(alpha), by the model's ``muscle_model`` (``geometry`` as in
    ``muscle_state``)."""
    l_m, v_m, cos_alpha = fibre_state(model, q, qd, geometry)
    passive = passive_force(l_m, model.l_opt, model.pe_shape, model.pe_strain) if model.passive_fibres else 0.0
    if model.muscle_model == "degroote-fregly":
        v_norm = v_m / model.v_vm
        active = a * dgf_active_force_length(l_m / model.l_opt, model.fl_width_scale) * dgf_force_velocity(v_norm)
        return model.f_max * (active + passive + model.fiber_damping * v_norm) * cos_alpha
    f_lce = force_length(l_m, model.l_opt, model.fl_width)
    v_max = max_velocity(a, f_lce, model.v_vm, model.v_er)
    f_vce = force_velocity(v_m, v_max, model.v_sh, model.v_shl, model.v_ml)
    return model.f_max * (a * f_lce * f_vce + passive) * cos_alpha


def muscle_torque(model: Model, q, force):
    """Joint torques of muscle forces [N·m], (nbatch, 4): tau_j = sum_i r_ij(q) f_i."""
    _, arm = muscle_geometry(model, q)
    return np.einsum("bm,bmj->bj", force, arm)


def limit_torque(model: Model, q, qd):
    """Passive joint-limit plus joint damping torque, plus the capsule moments
    (``Model.joint_capsule``) [N·m], shape (nbatch, 4)."""
    over = q - model.joint_max
    under = model.joint_min - q
    k, s, c = model.limit_stiffness, model.limit_angle_scale, model.limit_damping
    tau = np.where(over > 0, -k * np.expm1(np.maximum(over, 0) / s) - c * qd, 0.0)
    tau += np.where(under > 0, k * np.expm1(np.maximum(under, 0) / s) - c * qd, 0.0)
    moment, scale = model.joint_capsule[:, 0], model.joint_capsule[:, 1]
    return tau - model.joint_damping * qd + np.where(moment != 0.0, moment * np.exp(-q / scale), 0.0)


# --- rigid chain (method.md section 5) ------------------------------------------------------


def _rotate(phi, vec):
    """Vectors given as (forward, along) in frames tilted by phi, in world (x, y)."""
    c, s = np.cos(phi), np.sin(phi)
    x, y = vec[..., 0], vec[..., 1]
    out = np.empty(np.broadcast_shapes(c.shape, x.shape) + (2,))
    out[..., 0] = x * c + y * s
    out[..., 1] = -x * s + y * c
    return out


def _perp(v):
    """d R(phi) v / d phi of world vectors v (..., 2): (v_y, -v_x)."""
    return v[..., ::-1] * _FLIP


_FLIP = np.array([1.0, -1.0])


@dataclasses.dataclass(frozen=True)
class Kinematics:
    """Positions and Jacobians of the chain at q (batch axis first)."""

    phi: np.ndarray
    """Link orientations [rad], (nbatch, 4)."""
    joint_pos: np.ndarray
    """Joint positions [m], (nbatch, 4, 2): ankle, knee, hip, lumbar."""
    body_pos: np.ndarray
    """Body COM positions [m], (nbatch, nbody, 2)."""
    jacobian: np.ndarray
    """d body_pos / d q [m/rad], (nbatch, nbody, 2, 4)."""
    bias_accel: np.ndarray
    """Body COM acceleration at qdd = 0 [m/s^2], (nbatch, nbody, 2) (needs qd; zero if None)."""
    links: np.ndarray
    """World vector of each link [m], (nbatch, 4, 2)."""
    slide: np.ndarray
    """d(knee centre) / d q_knee in the world [m/rad], (nbatch, 2) (zero for a hinge knee)."""
    joint_bias: np.ndarray | None = None
    """Joint position accelerations at qdd = 0 [m/s^2], (nbatch, 4, 2) (needs qd; zero if None)."""

    @property
    def joint_jacobian(self) -> np.ndarray:
        """d joint_pos / d q [m/rad], (nbatch, 4, 2, 4) (built when asked for)."""
        nbatch = self.links.shape[0]
        out = np.zeros((nbatch, NJOINT, 2, NJOINT))
        for k in range(1, NJOINT):
            out[:, k] = out[:, k - 1] + _perp(self.links[:, k - 1])[..., None] * _S[k - 1]
        out[:, 1:, :, 1] += self.slide[:, None]
        return out


def knee_shift(model: Model, q_knee):
    """The knee centre's translation d(q) in the shank frame [m] and its first and second
    derivatives in the knee angle, each (..., 2) as (forward, along): d = sum_k c_k q^k."""
    q = np.asarray(q_knee, dtype=np.float64)[..., None]
    c1, c2, c3 = model.knee_shift
    return (c1 * q + c2 * q**2 + c3 * q**3, c1 + 2.0 * c2 * q + 3.0 * c3 * q**2, 2.0 * c2 + 6.0 * c3 * q)


def kinematics(model: Model, q, qd=None) -> Kinematics:
    """Forward kinematics with Jacobians built column by column from the link geometry.

    A translating knee (``Model.knee_shift``) lengthens the shank's link vector to
    n_0 + d(q_knee): every body above the knee then also moves with dq_knee along
    D = R(phi_shank) d'(q_knee), and its acceleration at qdd = 0 gains
    2 phid_shank qd_knee dD/dphi + R(phi_shank) d'' qd_knee^2."""
    q = np.asarray(q, dtype=np.float64)
    nbatch = q.shape[0]
    phi = q @ _S.T
    local = np.broadcast_to(model.link_next, (nbatch, NJOINT, 2)).copy()
    shift, dshift, ddshift = knee_shift(model, q[:, 1])
    local[:, 0] += shift
    seg = _rotate(phi, local)  # world vector of each link, (b, 4, 2)
    joint_pos = np.zeros((nbatch, NJOINT, 2))
    joint_pos[:, 0] = (0.0, model.ankle_height)
    for k in range(1, NJOINT):
        joint_pos[:, k] = joint_pos[:, k - 1] + seg[:, k - 1]
    link = model.body_link
    com = _rotate(phi[:, link], model.body_com[None])  # (b, nbody, 2)
    body_pos = joint_pos[:, link] + com
    # d p / d phi_l: perpendicular of the link vector for links below the body's own link,
    # perpendicular of the COM offset for its own link; chain rule through S to q.
    below = (np.arange(NJOINT)[None, :] < link[:, None]).astype(np.float64)  # (nbody, 4): links below
    own = (np.arange(NJOINT)[None, :] == link[:, None]).astype(np.float64)
    dphi = below[None, :, None, :] * _perp(seg).transpose(0, 2, 1)[:, None]
    dphi += own[None, :, None, :] * _perp(com)[..., None]
    jacobian = dphi @ _S
    slide = _rotate(phi[:, 0], dshift)  # D = d(knee centre) / d q_knee in the world, (b, 2)
    above = (link >= 1)[None, :, None]
    jacobian[..., 1] += above * slide[:, None]
    bias = np.zeros((nbatch, model.nbody, 2))
    joint_bias = np.zeros((nbatch, NJOINT, 2))
    if qd is not None:
        qd = np.asarray(qd, dtype=np.float64)
        phid = qd @ _S.T
        bias -= np.einsum("bl,nlc->nbc", below, seg * phid[..., None] ** 2) + com * phid[:, link, None] ** 2
        knee_rate = qd[:, 1, None]
        centre = 2.0 * _perp(slide) * phid[:, 0, None] * knee_rate + _rotate(phi[:, 0], ddshift) * knee_rate**2
        bias += above * centre[:, None]
        # a joint's: each link vector below it turning (-phid^2 w), and the knee centre's own
        for k in range(1, NJOINT):
            joint_bias[:, k] = joint_bias[:, k - 1] - seg[:, k - 1] * phid[:, k - 1, None] ** 2
        joint_bias[:, 1:] += centre[:, None]
    return Kinematics(phi, joint_pos, body_pos, jacobian, bias, seg, slide, joint_bias)


@dataclasses.dataclass(frozen=True)
class SeatReaction:
    """The seat's push on the thigh at its contact points (``sim.types.SEAT_POINTS``): the
    normal forces, which depend on the state alone, and what the friction needs (``seat_friction``
    finds its force, which depends on every other force on the body)."""

    point: np.ndarray
    """Contact points on the thigh's axis [m], (nbatch, npoint, 2)."""
    force: np.ndarray
    """Force of the seat on each point [N], (nbatch, npoint, 2) (zero off the seat); the
    tangential part is the friction's share (zero as ``seat_reaction`` returns it)."""
    generalised: np.ndarray
    """Their joint-space force sum_p J_p^T F_p [N·m], (nbatch, 4)."""
    total: np.ndarray
    """Sum over the points [N], (nbatch, 2)."""
    moment: np.ndarray
    """Moment of the seat forces about the floor under the ankle [N·m], (nbatch,)."""
    share: np.ndarray
    """Each point's share of the normal force, N_p / sum N (zero off the seat), (nbatch, npoint):
    the friction force F acts on the points in these shares, at their centre of pressure."""
    row: np.ndarray
    """d(slip) / d qd: the joint-space force of a unit friction force [m/rad], (nbatch, 4)."""
    lift: np.ndarray
    """The same for the centre of pressure's height: d(height) / dq [m/rad], (nbatch, 4)."""
    slip: np.ndarray
    """The thigh's forward speed over the seat at the centre of pressure [m/s], (nbatch,)."""
    slip_bias: np.ndarray
    """Its acceleration at qdd = 0 [m/s^2], (nbatch,)."""
    limit: np.ndarray
    """mu sum N [N], (nbatch,): the most the friction can give."""
    lever: np.ndarray
    """Height of the centre of pressure above the floor [m], (nbatch,)."""

    def with_friction(self, friction) -> SeatReaction:
        """The same reaction with the friction force ``friction`` [N] (nbatch,) on the points."""
        friction = np.asarray(friction, dtype=np.float64)
        force = self.force.copy()
        force[..., 0] = self.share * friction[:, None]
        total = force.sum(1)
        moment = self.moment - self.lever * friction
        generalised = self.generalised + self.row * friction[:, None]
        return dataclasses.replace(self, force=force, total=total, moment=moment, generalised=generalised)


def seat_reaction(model: Model, q, qd) -> SeatReaction:
    """Unilateral spring-damper seat (``Model.seat``): at each contact point on the thigh's axis,
    over the seat (front_x - depth <= x <= front_x) and sunk below height + tissue by pen > 0,
    N = max(k pen - c v_y, 0), straight up. No friction yet: ``seat_friction`` gives it."""
    q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
    npoint, nbatch = len(SEAT_POINTS), len(q)
    if not model.has_seat:  # nothing to touch: skip the kinematics (dynamics calls this every step)
        zero, none = np.zeros((nbatch, npoint, 2)), np.zeros(nbatch)
        return SeatReaction(zero, zero, np.zeros_like(q), np.zeros((nbatch, 2)), none, np.zeros((nbatch, npoint)),
                            np.zeros_like(q), np.zeros_like(q), none, none, none, none)  # fmt: skip
    kin = kinematics(model, q, qd)
    height, front, depth, tissue, stiffness, damping, friction = model.seat
    points, forces, generalised, jacs, lifts, biases = [], [], np.zeros_like(q), [], [], []
    for share in SEAT_POINTS:
        point = kin.joint_pos[:, 1] + share * (kin.joint_pos[:, 2] - kin.joint_pos[:, 1])
        jac = kin.joint_jacobian[:, 1] + share * (kin.joint_jacobian[:, 2] - kin.joint_jacobian[:, 1])
        vel = np.einsum("ncj,nj->nc", jac, qd)
        pen = height + tissue - point[:, 1]
        over = (pen > 0.0) & (point[:, 0] <= front) & (point[:, 0] >= front - depth)
        normal = np.where(over, np.maximum(stiffness * pen - damping * vel[:, 1], 0.0), 0.0)
        force = np.stack([np.zeros_like(normal), normal], -1)
        points.append(point)
        forces.append(force)
        jacs.append(jac[:, 0])
        lifts.append(jac[:, 1])
        biases.append(kin.joint_bias[:, 1, 0] + share * (kin.joint_bias[:, 2, 0] - kin.joint_bias[:, 1, 0]))
        generalised += np.einsum("nc,ncj->nj", force, jac)
    point, force = np.stack(points, 1), np.stack(forces, 1)
    moment = (point[..., 0] * force[..., 1] - point[..., 1] * force[..., 0]).sum(1)
    normal = force[..., 1].sum(1)
    share = np.divide(force[..., 1], normal[:, None], out=np.zeros((nbatch, npoint)), where=normal[:, None] > 0)
    row = np.einsum("np,npj->nj", share, np.stack(jacs, 1))
    lift = np.einsum("np,npj->nj", share, np.stack(lifts, 1))
    slip_bias = (share * np.stack(biases, 1)).sum(1)
    lever = (share * point[..., 1]).sum(1)
    slip = np.einsum("nj,nj->n", row, qd)
    return SeatReaction(point, force, generalised, force.sum(1), moment, share, row, lift, slip, slip_bias,
                        friction * normal, lever)  # fmt: skip


def seat_friction(seat: SeatReaction, qdd_free, response) -> np.ndarray:
    """The seat's friction force [N] (nbatch,): static friction that holds the thigh where it
    sits, within mu N. With accelerations qdd_free [rad/s^2] (nbatch, 4) under every other force
    and response = M^-1 row (the accelerations per newton of friction), the friction F that
    makes the slip decay as d(slip)/dt = -slip / ``SEAT_STICK_TIME`` (at rest: stays at rest),
    clipped to +-mu N: the thigh then slides, the friction opposing it with mu N (Coulomb)."""
    mobility = np.einsum("nj,nj->n", seat.row, response)
    want = seat.slip / SEAT_STICK_TIME + np.einsum("nj,nj->n", seat.row, qdd_free) + seat.slip_bias
    on = (seat.limit > 0.0) & (mobility > 0.0)
    force = np.divide(-want, mobility, out=np.zeros_like(want), where=on)
    return np.clip(force, -seat.limit, seat.limit)


def mass_matrix(model: Model, q, kin: Kinematics | None = None) -> np.ndarray:
    """Joint-space mass matrix M(q) [kg·m^2], shape (nbatch, 4, 4); ``kin``: ``kinematics(model,
    q)`` (with or without qd) when the caller has it."""
    kin = kinematics(model, q) if kin is None else kin
    jac = kin.jacobian  # (n, nbody, 2, 4)
    weighted = (jac * np.sqrt(model.body_mass)[None, :, None, None]).reshape(len(jac), -1, 4)
    mass = np.matmul(weighted.transpose(0, 2, 1), weighted)
    rot = _S[model.body_link]  # d phi_body / d q, (nbody, 4)
    mass += np.einsum("b,bi,bj->ij", model.body_inertia, rot, rot)[None]
    return mass


def energy(model: Model, q, qd) -> np.ndarray:
    """Kinetic + gravitational potential energy of the chain [J], shape (nbatch,)."""
    kin = kinematics(model, q)
    kinetic = 0.5 * np.einsum("ni,nij,nj->n", qd, mass_matrix(model, q), qd)
    potential = model.gravity * kin.body_pos[:, :, 1] @ model.body_mass
    return kinetic + potential


@dataclasses.dataclass(frozen=True)
class Dynamics:
    """Everything one step needs at (q, qd, a), batch axis first."""

    qdd: np.ndarray
    """Joint accelerations [rad/s^2], (nbatch, 4)."""
    joint_torque: np.ndarray
    """Muscle joint torques tau_j = sum_i r_ij f_i [N·m], (nbatch, 4)."""
    passive_torque: np.ndarray
    """Joint-limit and damping torques [N·m], (nbatch, 4)."""
    muscle_force: np.ndarray
    """[N], (nbatch, nmuscle)."""
    muscle_rate: np.ndarray
    """Muscle-tendon lengthening rate [m/s], (nbatch, nmuscle)."""
    body_pos: np.ndarray
    """Body COMs [m], (nbatch, nbody, 2)."""
    body_vel: np.ndarray
    """Body COM velocities [m/s], (nbatch, nbody, 2)."""
    body_force: np.ndarray
    """N_b = m_b (pddot_b - g) [N], (nbatch, nbody, 2)."""
    grf: np.ndarray
    """Ground reaction force on the foot [N], (nbatch, 2)."""
    cop: np.ndarray
    """Centre of pressure x [m] (relative to the ankle), (nbatch,)."""
    seat_force: np.ndarray
    """Force of the seat on the body [N], (nbatch, 2) (zero without a seat or off it)."""
    seat_moment: np.ndarray | None = None
    """Moment of the seat's forces about the floor under the ankle [N·m], (nbatch,)."""

    def support_margin(self, model: Model) -> np.ndarray:
        """How far inside its support the body's COP lies [m], (nbatch,) (``support_margin``)."""
        return support_margin(model, self.cop, self.grf[:, 1], self.seat_force[:, 1], self.seat_moment)[0]


def support_margin(model: Model, cop, grf_y, seat_y, seat_moment) -> tuple[np.ndarray, np.ndarray]:
    """How far inside its support the body's COP lies [m] (negative outside), and the COP of feet
    and seat together [m] (NaN off the seat), from the feet's COP and vertical force and the
    seat's vertical force and moment about the floor under the ankle: on the feet alone, the
    feet's COP within heel..toe; while a seat carries the body, the joint COP within the seat's
    rear edge..toe (sitting on a seat is balanced however the feet's own share is placed)."""
    cop, grf_y = np.asarray(cop, dtype=np.float64), np.asarray(grf_y, dtype=np.float64)
    inside = np.minimum(cop - model.heel_x, model.toe_x - cop)
    both = np.full(cop.shape, np.nan)
    if not model.has_seat:
        return inside, both
    on = np.asarray(seat_y) > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        both[on] = ((cop * grf_y + seat_moment) / (grf_y + seat_y))[on]
    rear = model.seat[1] - model.seat[2]
    return np.where(on, np.minimum(both - rear, model.toe_x - both), inside), both


def forward_dynamics(model: Model, q, qd, tau):
    """qdd = M^-1 (tau + Q_gravity - Q_velocity) for given joint torques [rad/s^2]."""
    kin = kinematics(model, q, qd)
    gravity = np.array([0.0, -model.gravity])
    force = model.body_mass[None, :, None] * (gravity - kin.bias_accel)
    rhs = tau + np.einsum("nbc,nbcj->nj", force, kin.jacobian)
    mass = mass_matrix(model, q)
    free = ~model.joint_locked
    qdd = np.zeros_like(rhs)
    qdd[:, free] = np.linalg.solve(mass[:, free][:, :, free], rhs[:, free, None])[..., 0]
    return qdd, kin


def dynamics(model: Model, q, qd, a) -> Dynamics:
    """Muscle forces, torques, accelerations, segment forces, GRF and COP at one state."""
    q, qd, a = (np.asarray(x, dtype=np.float64) for x in (q, qd, a))
    force = muscle_force(model, q, qd, a)
    _, rate = muscle_state(model, q, qd)
    torque = muscle_torque(model, q, force)
    passive = limit_torque(model, q, qd)
    seat = seat_reaction(model, q, qd)
    qdd, kin = forward_dynamics(model, q, qd, torque + passive + seat.generalised)
    if model.has_seat:  # the friction holds the thigh on the seat (seat_friction)
        free = ~model.joint_locked
        response = np.zeros_like(qdd)
        mass = mass_matrix(model, q, kin)[:, free][:, :, free]
        response[:, free] = np.linalg.solve(mass, seat.row[:, free, None])[..., 0]
        friction = seat_friction(seat, qdd, response)
        seat = seat.with_friction(friction)
        qdd = qdd + response * friction[:, None]
    vel = np.einsum("nbcj,nj->nbc", kin.jacobian, qd)
    acc = np.einsum("nbcj,nj->nbc", kin.jacobian, qdd) + kin.bias_accel
    gravity = np.array([0.0, -model.gravity])
    body_force = model.body_mass[None, :, None] * (acc - gravity)
    foot_force = -model.foot_mass * gravity
    grf = body_force.sum(1) + foot_force - seat.total
    # Moment balance about the origin (floor under the ankle): x_cop R_y equals the rate of
    # angular momentum minus the gravity moment, sum_b p_b x N_b - I_b phidd_b, less the moment
    # of the seat's forces.
    phidd = qdd @ _S.T
    cross = kin.body_pos[..., 0] * body_force[..., 1] - kin.body_pos[..., 1] * body_force[..., 0]
    moment = cross.sum(1) - phidd[:, model.body_link] @ model.body_inertia - seat.moment
    moment += model.foot_com[0] * foot_force[1] - model.foot_com[1] * foot_force[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        cop = moment / grf[:, 1]
    return Dynamics(qdd, torque, passive, force, rate, kin.body_pos, vel, body_force, grf, cop, seat.total, seat.moment)


def rollout(
    model: Model,
    q,
    qd,
    a,
    control,
    steps: int,
    *,
    dt: float = 1e-3,
    activation_dynamics: bool = False,
    record_every: int = 0,
) -> RolloutResult:
    """Semi-implicit Euler rollout of a batch; same contract as ``sim.Simulator.rollout``."""
    q, qd, a = (np.array(x, dtype=np.float64) for x in (q, qd, a))
    control = np.asarray(control, dtype=np.float64)
    if control.ndim == 2:
        control = control[:, None, :]
    nbatch, nseg = control.shape[0], control.shape[1]
    per_seg = steps // nseg
    locked = model.joint_locked
    works = np.zeros((4, nbatch))
    margin = np.full(nbatch, 1e30)
    flags = np.zeros(nbatch, np.int32)
    alive = np.ones(nbatch, bool)
    seat_force = np.zeros(nbatch)
    record = []
    for step in range(steps):
        u = np.clip(control[:, step // per_seg], 0.0, 1.0)
        if activation_dynamics:
            used = a
            tau = np.where(u > a, model.tau_activation, model.tau_deactivation)
            a_next = np.clip(a + dt * (u - a) / tau, model.activation_min, 1.0)
        else:
            used = a_next = u
        dyn = dynamics(model, q, qd, used)
        power = np.abs(dyn.joint_torque * qd).sum(1)
        seg_power = np.abs((dyn.body_force * dyn.body_vel).sum(2)).sum(1)
        mus_power = np.abs(dyn.muscle_force * dyn.muscle_rate).sum(1)
        effort = (used**2).sum(1)
        step_works = np.stack([power, seg_power, mus_power, effort]) * dt
        inside = dyn.support_margin(model)
        lost = ~(inside >= 0.0) | ~(dyn.grf[:, 1] >= 0.0)
        qd_new = np.where(locked, 0.0, qd + dyn.qdd * dt)
        q_new = q + qd_new * dt
        bad = ~(np.isfinite(q_new).all(1) & np.isfinite(qd_new).all(1))
        out = ((q_new < model.joint_min) | (q_new > model.joint_max)).any(1)
        # Candidates that went non-finite stop (as the kernel breaks out of its loop).
        works[:, alive] += step_works[:, alive]
        margin[alive] = np.minimum(margin[alive], np.where(np.isnan(inside), -1e30, inside)[alive])
        flags[alive] |= np.where(lost, FLAG_BALANCE, 0)[alive]
        flags[alive] |= np.where(out, FLAG_JOINT_LIMIT, 0)[alive]
        flags[alive] |= np.where(bad, FLAG_NONFINITE, 0)[alive]
        a[alive] = a_next[alive]
        seat_force[alive] = dyn.seat_force[alive, 1]
        keep = alive & ~bad
        q[keep], qd[keep] = q_new[keep], qd_new[keep]
        alive = keep
        if record_every and (step + 1) % record_every == 0:
            record.append((step + 1, q.copy(), qd.copy(), a.copy()))
    trajectory = None
    if record_every:
        trajectory = Trajectory(
            step=np.array([r[0] for r in record]),
            q=np.stack([r[1] for r in record], 1),
            qd=np.stack([r[2] for r in record], 1),
            activation=np.stack([r[3] for r in record], 1),
        )
    return RolloutResult(
        q=q,
        qd=qd,
        activation=a,
        torque_work=works[0],
        segment_work=works[1],
        muscle_work=works[2],
        effort=works[3],
        cop_margin=margin,
        flags=flags,
        trajectory=trajectory,
        seat_force=seat_force,
    )
