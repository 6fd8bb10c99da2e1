"""Host-side data of the planar musculoskeletal model and of a batched rollout.

Conventions (one place, used everywhere; see README "Conventions"):
- SI units: m, kg, s, rad, N, N·m. Degrees appear only in model files and reports.
- Sagittal plane, x forward (the way the subject faces), y up, origin on the floor under the
  ankle joint.
- Generalised coordinates q = (ankle, knee, hip, lumbar) joint angles, all zero standing
  upright; positive = ankle dorsiflexion, knee flexion, hip flexion, trunk (lumbar) flexion.
- Segment orientation phi: the angle of a segment's long axis from vertical, positive when its
  proximal end tilts forward. phi_shank = q_ankle, phi_thigh = phi_shank - q_knee,
  phi_pelvis = phi_thigh + q_hip, phi_chest = phi_pelvis + q_lumbar (JOINT_SIGN below).
- A muscle's moment arm r_ij is positive when its tension turns joint j in the positive
  direction (flexors and dorsiflexors have r > 0).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from muscleplan.errors import InputError

JOINT_NAMES: tuple[str, ...] = ("ankle", "knee", "hip", "lumbar")
"""The chain's joints, distal to proximal. Joint k rotates link k."""

LINK_NAMES: tuple[str, ...] = ("shank", "thigh", "pelvis", "chest")
"""The moving links; link k turns about joint k. The foot is fixed to the floor."""

JOINT_SIGN: tuple[float, ...] = (1.0, -1.0, 1.0, 1.0)
"""phi_k = sum_{j<=k} JOINT_SIGN[j] * q_j: knee flexion tilts the thigh backwards."""

NJOINT = 4

SEAT_POINTS: tuple[float, ...] = (1.0, 0.5)
"""Where the seat touches the thigh: fractions of the knee-to-hip vector from the knee (the hip
centre, over the ischial tuberosities, and mid-thigh)."""
SEAT_STICK_TIME = 0.01
"""Time constant [s] of the seat's static friction: it gives the force (within mu N) under which
the thigh's slip over the seat decays as d(slip)/dt = -slip / SEAT_STICK_TIME, so a thigh at rest
on the seat stays there under any load the friction can bear (``sim.reference.seat_friction``).
At least the largest time step (0.01 s), so the step never overshoots."""

FLAG_BALANCE = 1
"""Centre of pressure left the foot (heel..toe) or the vertical ground reaction went negative."""
FLAG_JOINT_LIMIT = 2
"""A joint angle left its range."""
FLAG_NONFINITE = 4
"""The state became NaN or infinite; the candidate stopped being integrated."""


@dataclasses.dataclass(frozen=True)
class Model:
    """A validated planar musculoskeletal model (float64, SI units).

    Built by ``sim.load_model`` / ``sim.preset`` / ``sim.build_model``; never edited in place
    (use ``dataclasses.replace`` and ``Model.validate``).
    """

    name: str
    gravity: float
    """Gravitational acceleration magnitude [m/s^2] (acts along -y)."""

    joint_min: np.ndarray
    """Lower joint limits [rad], shape (4,)."""
    joint_max: np.ndarray
    """Upper joint limits [rad], shape (4,)."""
    joint_locked: np.ndarray
    """True where the joint is locked (held at its start angle), shape (4,), bool."""
    joint_damping: np.ndarray
    """Viscous joint damping [N·m·s/rad], shape (4,)."""
    limit_stiffness: float
    """Joint-limit torque scale k [N·m]: tau = -k (exp(d / s) - 1) for a penetration d > 0."""
    limit_angle_scale: float
    """Joint-limit angle scale s [rad]."""
    limit_damping: float
    """Damping inside the limit zone [N·m·s/rad]."""

    link_next: np.ndarray
    """Position of the next joint in each link's frame [m] as (forward, along), shape (4, 2).
    Row 3 (chest) is unused."""

    body_names: tuple[str, ...]
    body_link: np.ndarray
    """Link each moving body rides on (0..3), shape (nbody,), int."""
    body_mass: np.ndarray
    """Body mass [kg], shape (nbody,)."""
    body_com: np.ndarray
    """Body centre of mass in its link's frame [m] as (forward, along), shape (nbody, 2)."""
    body_inertia: np.ndarray
    """Sagittal moment of inertia about the body's COM [kg·m^2], shape (nbody,)."""

    ankle_height: float
    """Ankle joint height above the floor [m]."""
    heel_x: float
    """Heel contact point, x relative to the ankle [m] (negative: behind)."""
    toe_x: float
    """Toe contact point, x relative to the ankle [m]."""
    foot_mass: float
    """Foot mass [kg] (static; enters the ground reaction)."""
    foot_com: np.ndarray
    """Foot COM (x, y) in the world frame [m], shape (2,)."""

    muscle_names: tuple[str, ...]
    f_max: np.ndarray
    """Maximal isometric force F_max [N], shape (nmuscle,)."""
    l_opt: np.ndarray
    """Optimal contractile-element length l_ce0 [m], shape (nmuscle,)."""
    fl_width: np.ndarray
    """Force-length Gaussian width l_cesh [m], shape (nmuscle,)."""
    l_tendon: np.ndarray
    """Rigid tendon (slack) length l_ts [m], shape (nmuscle,)."""
    l_rest: np.ndarray
    """Muscle-tendon length l_r at the rest angles [m], shape (nmuscle,)."""
    rest_angle: np.ndarray
    """Joint angles theta_r at which the length is l_r [rad], shape (nmuscle, 4)."""
    moment_arm: np.ndarray
    """Moment arms r_ij standing (q = 0) [m], shape (nmuscle, 4); zero on joints not spanned.
    For pulley muscles they are constant; the physics uses the path (``path_*``) everywhere."""
    v_sh: np.ndarray
    """Force-velocity shortening curvature V_sh [-], shape (nmuscle,)."""
    v_shl: np.ndarray
    """Force-velocity lengthening curvature V_shl [-], shape (nmuscle,)."""
    v_ml: np.ndarray
    """Eccentric force asymptote V_ml [-], shape (nmuscle,)."""
    v_vm: np.ndarray
    """Maximal shortening velocity V_vm [m/s], shape (nmuscle,)."""
    v_er: np.ndarray
    """Activation/length dependence of v_max, V_er [-], shape (nmuscle,)."""
    pe_shape: np.ndarray
    """Passive fibre exponential shape k_pe [-], shape (nmuscle,)."""
    pe_strain: np.ndarray
    """Passive fibre strain at F_max, eps_0 [-], shape (nmuscle,)."""
    path_joints: np.ndarray
    """The joints (x0, x1) of each muscle's length polynomial, shape (nmuscle, 2), int; a
    one-joint path names its joint twice (``sim.paths``)."""
    path_order: np.ndarray
    """Order of each length polynomial (1: constant moment arms), shape (nmuscle,), int."""
    path_coef: np.ndarray
    """Length polynomial coefficients [m per rad^k] in ``sim.paths``' fixed layout, of our
    angles, shape (nmuscle, sim.paths.NCOEF)."""
    pennation: np.ndarray
    """Pennation angle at optimal fibre length [rad], shape (nmuscle,) (rigid tendon: the
    fibre's width l_opt sin(alpha_0) stays constant)."""
    fl_width_scale: np.ndarray
    """DeGroote-Fregly: active force-length width factor (Moco's squat example: 1.5)."""
    fiber_damping: np.ndarray
    """DeGroote-Fregly: fibre damping beta, force += F_max beta v / v_max [-], shape (nmuscle,)."""

    tau_activation: float
    """Activation time constant [s] (first-order activation dynamics)."""
    tau_deactivation: float
    """Deactivation time constant [s]."""
    activation_min: float
    """Lowest activation under activation dynamics [-]."""
    activation_dynamics: bool = False
    """Whether plans drive the muscles through the first-order activation dynamics above (the
    planner's simulator integrates them; the controls are then excitations) or set the
    activations directly (Moco's squat example: activation = control). Off in both presets for
    now (README: the search does not yet complete the squat through them)."""

    muscle_model: str = "hill-stroeve"
    """'hill-stroeve' (the paper's) or 'degroote-fregly' (DeGroote et al. 2016, as OpenSim's
    DeGrooteFregly2016Muscle with a rigid tendon)."""
    passive_fibres: bool = True
    """Parallel-elastic fibre force on (Moco's squat example turns it off)."""
    legs: int = 2
    """How many legs the chain stands for: 2 (both lumped into one, the paper's body: masses and
    muscle forces are of both legs) or 1 (Moco's squat model: one leg)."""

    knee_shift: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((3, 2)))
    """Translation of the knee centre with the knee angle (OpenSim's CustomJoint with spline
    translations, e.g. Rajagopal 2016 and Moco's squat model): the knee sits at
    n_shank + d(q_knee) in the shank frame, d(q) = sum_k knee_shift[k-1] q^k for k = 1..3
    [m per rad^k] as (forward, along), so d(0) = 0 and ``link_next[0]`` is the standing knee.
    Zero: a pin (the paper's body). The thigh and everything above move with the centre."""

    joint_capsule: np.ndarray = dataclasses.field(default_factory=lambda: np.array([[0.0, 1.0]] * 4))
    """A passive moment near full extension, per joint, as (moment A [N·m], angle scale s [rad]):
    tau = A exp(-q / s), flexing for A > 0 and fading as the joint flexes (s > 0); A = 0: none.
    The ``paper`` knee's is Riener & Edrich (1999)'s extension term (the joint capsule and
    ligaments resisting the last degrees of extension), which holds a standing knee against
    gravity without its flexors, as in quiet standing."""

    seat: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(7))
    """An optional seat under the thighs (all zero: none), as (height, front_x, depth, tissue,
    stiffness, damping, friction): the seat top's height above the floor [m], its front edge's x
    relative to the ankle [m] and its depth behind that edge [m]; the soft tissue between the
    thigh's axis and the seat [m]; a unilateral spring-damper [N/m, N·s/m] at two contact points
    on the thigh's axis (the hip centre and mid-thigh, ``SEAT_POINTS``); Coulomb friction
    coefficient [-] (static friction up to mu times the normal force, then sliding at mu N:
    ``SEAT_STICK_TIME``)."""

    sources: dict = dataclasses.field(default_factory=dict, compare=False)
    """Citation of every number, keyed like the model file ("muscle.vasti", "segment.head")."""

    @property
    def nbody(self) -> int:
        return len(self.body_names)

    @property
    def nmuscle(self) -> int:
        return len(self.muscle_names)

    @property
    def knee_translates(self) -> bool:
        """True when the knee centre moves with the knee angle (``knee_shift`` non-zero)."""
        return bool(np.any(self.knee_shift != 0.0))

    @property
    def has_seat(self) -> bool:
        """True when the model has a seat (``seat`` height > 0)."""
        return bool(self.seat[0] > 0.0)

    @property
    def total_mass(self) -> float:
        """Mass of the whole body [kg], foot included."""
        return float(self.body_mass.sum() + self.foot_mass)

    def muscle_index(self, name: str) -> int:
        try:
            return self.muscle_names.index(name)
        except ValueError:
            raise InputError(
                f"model {self.name!r}: unknown muscle {name!r}; it has {', '.join(self.muscle_names)}"
            ) from None


@dataclasses.dataclass(frozen=True)
class RolloutResult:
    """What a batched rollout returns, per candidate (batch axis first).

    Cost terms follow method.md section 6, each accumulated as sum |.| * dt over the steps.
    """

    q: np.ndarray
    """Final joint angles [rad], shape (nbatch, 4)."""
    qd: np.ndarray
    """Final joint velocities [rad/s], shape (nbatch, 4)."""
    activation: np.ndarray
    """Final activations [-], shape (nbatch, nmuscle)."""
    torque_work: np.ndarray
    """sum_t sum_j |tau_j * qd_j| dt, muscle joint torques [J], shape (nbatch,)."""
    segment_work: np.ndarray
    """sum_t sum_b |N_b . pdot_b| dt with N_b = m_b (pddot_b - g) [J], shape (nbatch,)."""
    muscle_work: np.ndarray
    """sum_t sum_i |f_i * dl_i| dt [J], shape (nbatch,)."""
    effort: np.ndarray
    """sum_t sum_i a_i^2 dt [s], shape (nbatch,)."""
    cop_margin: np.ndarray
    """Smallest distance of the COP inside the foot over the steps [m] (negative: outside),
    shape (nbatch,)."""
    flags: np.ndarray
    """Bitwise OR of FLAG_* over the steps, shape (nbatch,), int32."""
    trajectory: Trajectory | None = None
    seat_force: np.ndarray | None = None
    """Vertical seat reaction at the last step [N], shape (nbatch,): > 0 while still seated
    (zero after seat-off and for models without a seat)."""

    @property
    def cost(self) -> np.ndarray:
        """The paper's transition cost g = torque + segment + muscle work [J], shape (nbatch,)."""
        return self.torque_work + self.segment_work + self.muscle_work

    @property
    def feasible(self) -> np.ndarray:
        """True where no flag was raised, shape (nbatch,)."""
        return self.flags == 0

    def take(self, rows) -> RolloutResult:
        """The candidates ``rows`` (an index array or a slice), in that order."""
        trajectory = self.trajectory
        if trajectory is not None:
            t = trajectory
            trajectory = Trajectory(t.step, t.q[rows], t.qd[rows], t.activation[rows])
        fields = {
            f.name: getattr(self, f.name)[rows]
            for f in dataclasses.fields(self)
            if f.name != "trajectory" and getattr(self, f.name) is not None
        }
        return dataclasses.replace(self, **fields, trajectory=trajectory)


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """States recorded every ``record_every`` steps (after the step), batch axis first."""

    step: np.ndarray
    """Step count after which each sample was taken, shape (nrecord,)."""
    q: np.ndarray
    """Joint angles [rad], shape (nbatch, nrecord, 4)."""
    qd: np.ndarray
    """Joint velocities [rad/s], shape (nbatch, nrecord, 4)."""
    activation: np.ndarray
    """Activations [-], shape (nbatch, nrecord, nmuscle)."""
