"""Export the rigid chain of a model as MuJoCo MJCF (muscles left out; joints torque-driven).

Used by the tests and the benchmark as an independent rigid-body reference; also lets users
open the body in MuJoCo. Our sagittal (x, y) plane maps to MuJoCo's (x, z); hinges turn
about y, so a positive MuJoCo angle tilts a link forward exactly when our phi grows.
"""

from __future__ import annotations

from muscleplan.sim.types import JOINT_NAMES, JOINT_SIGN, LINK_NAMES, NJOINT, Model


def _vec(*values: float) -> str:
    return " ".join(f"{v:.17g}" for v in values)


def to_mjcf(model: Model, *, dt: float = 1e-3, actuators: bool = True, pin_knee: bool = False) -> str:
    """MJCF text of the chain: one hinge per free joint, motors with gear 1 if ``actuators``.

    Locked joints become welds. Gravity on, contacts off, no damping or armature, Euler
    (semi-implicit) integration at ``dt``, so ``qacc`` equals our rigid-chain accelerations.
    A knee whose centre translates (``Model.knee_shift``) has no hinge equivalent: it is refused
    unless ``pin_knee``, which exports it as a pin at the standing knee centre.
    """
    if model.knee_translates and not pin_knee:
        raise ValueError(
            f"model {model.name!r}: its knee centre translates with the knee angle, which an MJCF hinge "
            "cannot express; pass pin_knee=True to export a pin at the standing knee centre"
        )
    inertials: dict[int, list[str]] = {k: [] for k in range(NJOINT)}
    for name, link, mass, com, inertia in zip(
        model.body_names, model.body_link, model.body_mass, model.body_com, model.body_inertia
    ):
        inertials[int(link)].append(
            f'<body name="{name}_body" pos="0 0 0"><inertial pos="{_vec(com[0], 0, com[1])}" '
            f'mass="{mass:.17g}" diaginertia="{_vec(inertia, inertia, inertia)}"/></body>'
        )
    xml, close = [], []
    pos = (0.0, 0.0, model.ankle_height)
    for k in range(NJOINT):
        xml.append(f'<body name="{LINK_NAMES[k]}" pos="{_vec(*pos)}">')
        if not model.joint_locked[k]:
            xml.append(
                f'<joint name="{JOINT_NAMES[k]}" type="hinge" axis="{_vec(0, JOINT_SIGN[k], 0)}" limited="false"/>'
            )
        xml.extend(inertials[k])
        close.append("</body>")
        nxt = model.link_next[k]
        pos = (nxt[0], 0.0, nxt[1])
    motors = "".join(f'<motor joint="{JOINT_NAMES[k]}" gear="1"/>' for k in range(NJOINT) if not model.joint_locked[k])
    return (
        f'<mujoco model="{model.name}">'
        f'<compiler angle="radian" inertiafromgeom="false"/>'
        f'<option timestep="{dt:.17g}" gravity="0 0 {-model.gravity:.17g}" integrator="Euler">'
        f'<flag contact="disable"/></option>'
        f"<worldbody>{''.join(xml)}{''.join(close)}</worldbody>"
        + (f"<actuator>{motors}</actuator>" if actuators else "")
        + "</mujoco>"
    )
