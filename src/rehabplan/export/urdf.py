"""The patient's scaled leg as a URDF kinematic tree, exact to rehabplan's kinematics.

Tree (root ``pelvis``, fixed to the bed; x anterior, y superior, z to the patient's right)::

    pelvis ─ hip_flexion (z) ─ hip_adduction (x) ─ hip_internal_rotation (y) ─ femur
      femur ─ knee_translation_x (prismatic x) ─ knee_translation_y (prismatic y)
            ─ knee_flexion (−z) ─ tibia
      tibia ─ ankle_dorsiflexion (z, at the ankle centre) ─ ankle_inversion (x)
            ─ ankle_internal_rotation (y) ─ foot ─ foot_point (fixed: the point the robot holds)
    pelvis ─ robot_base (fixed: the robot program's base pose)

The revolute joints are rehabplan's seven DOFs with their ranges; each ball joint is three
revolute joints about one centre with massless links between them (``R = Rz Rx Ry``, as
:mod:`rehabplan.model.kinematics`).  The knee's moving centre, the tibia origin
``t(θ)`` in the femur frame (natural cubic splines of the OpenSim knee angle θ = −knee_flexion),
is the two prismatic joints, translated before the flexion rotation; URDF cannot express a
spline coupling (``mimic`` is linear), so their positions ``t_x(θ)``, ``t_y(θ)`` are part of
every joint state (:meth:`LegUrdf.joint_states`).  A left leg is the mirror image: offsets with
z negated, the x and y rotation axes negated (``M R(n, a) M = R(−M n, a)``,
``M = diag(1, 1, −1)``), inertias ``M I M``, so that every angle keeps its anatomical meaning.

Visual and collision shapes are simple solids sized from the segments: cylinders along thigh and
shank (radius a fixed share of their length), a box from heel to toe, and a box for the pelvis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.config import Sex, Side
from rehabplan.export.rotations import (
    align_z,
    quaternion_matrix,
    quaternion_multiply,
    quaternion_of_rpy,
    rotation_of,
    rpy_of,
)
from rehabplan.export.urdf_xml import COLOURS, Joint, Link, joint_xml, link_xml
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import DOF_NAMES, N_DOF
from rehabplan.robot.base_pose import BasePose

KNEE_TRANSLATIONS = ("knee_translation_x", "knee_translation_y")
"""The prismatic joints of the moving knee centre (m)."""
JOINT_NAMES = DOF_NAMES + KNEE_TRANSLATIONS
"""Movable joints, in the order of every joint state: the 7 DOFs (rad), then the knee's
translations (m)."""
ROOT, BASE, FOOT_POINT = "pelvis", "robot_base", "foot_point"
"""Frame names: the bed-fixed root, the robot base and the held point of the foot."""
THIGH_RADIUS, SHANK_RADIUS = 0.14, 0.11
"""Radius of the thigh's and shank's cylinders, as a share of their length."""
FOOT_WIDTH, FOOT_HEIGHT = 0.35, 0.25
"""Width and height of the foot's box, as shares of its heel-to-toe length."""
PELVIS_BOX = (0.11, 0.12, 0.19)
"""The pelvis box's x, y, z size as shares of stature."""


@dataclass(frozen=True)
class LegUrdf:
    """The URDF of one patient's leg and the robot base.

    Attributes
    ----------
    model : LegModel
        The patient's model.
    links : tuple[Link, ...]
    joints : tuple[Joint, ...]
        In tree order (every parent before its children).
    """

    model: LegModel
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]

    @property
    def movable(self) -> tuple[Joint, ...]:
        """The joints that move, in :data:`JOINT_NAMES` order."""
        by_name = {j.name: j for j in self.joints}
        return tuple(by_name[name] for name in JOINT_NAMES)

    @property
    def fixed(self) -> tuple[Joint, ...]:
        """The fixed joints (robot base, foot point)."""
        return tuple(j for j in self.joints if j.kind == "fixed")

    def joint_states(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of :data:`JOINT_NAMES` at (n, 7) angles and rates.

        Parameters
        ----------
        q, qd : numpy.ndarray
            (n, 7) joint angles (rad) and velocities (rad/s).

        Returns
        -------
        tuple of numpy.ndarray
            (n, 9) positions (rad, then m) and velocities (rad/s, then m/s): the 7 DOFs, then
            the knee centre's ``t_x(θ)``, ``t_y(θ)`` and their rates ``t'(θ) θ̇`` (θ = −q₃).
        """
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        knee = self.model.scaled.geometry.knee
        theta = -q[:, 3]
        shift, rate = knee(theta)[:, :2], knee(theta, 1)[:, :2] * (-qd[:, 3:4])
        return np.hstack([q, shift]), np.hstack([qd, rate])

    def transforms(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each movable joint's child frame in its parent frame at ``positions``.

        Parameters
        ----------
        positions : numpy.ndarray
            (n, 9) joint positions in :data:`JOINT_NAMES` order (rad, m).

        Returns
        -------
        tuple of numpy.ndarray
            (n, 9, 3) translations (m) and (n, 9, 4) quaternions (x, y, z, w):
            ``T = T(xyz, rpy) · motion(axis, position)``.
        """
        p = np.asarray(positions, dtype=float)
        n = p.shape[0]
        translation = np.empty((n, len(JOINT_NAMES), 3))
        rotation = np.empty((n, len(JOINT_NAMES), 4))
        for k, joint in enumerate(self.movable):
            q0 = quaternion_of_rpy(joint.rpy[None, :])[0]
            if joint.kind == "revolute":
                half = 0.5 * p[:, k]
                motion = np.column_stack([np.outer(np.sin(half), joint.axis), np.cos(half)])
                translation[:, k] = joint.xyz
                rotation[:, k] = quaternion_multiply(q0, motion)
            else:
                translation[:, k] = joint.xyz + np.outer(
                    p[:, k], rotation_of(joint.rpy) @ joint.axis
                )
                rotation[:, k] = q0
        return translation, rotation

    def fixed_transform(self, joint: Joint) -> tuple[np.ndarray, np.ndarray]:
        """(3,) translation (m) and (4,) quaternion (x, y, z, w) of a fixed joint."""
        return joint.xyz, quaternion_of_rpy(joint.rpy[None, :])[0]

    def foot_point(self, q: np.ndarray) -> np.ndarray:
        """(n, 3) the ``foot_point`` frame's origin in the pelvis frame, by this tree's forward
        kinematics at (n, 7) angles ``q`` (rad) (m)."""
        positions, _ = self.joint_states(q, np.zeros_like(q))
        translation, rotation = self.transforms(positions)
        n = positions.shape[0]
        origin, rot = np.zeros((n, 3)), np.broadcast_to(np.eye(3), (n, 3, 3))
        chain = [JOINT_NAMES.index(j.name) for j in self.joints if j.kind != "fixed"]
        for k in chain:  # the movable joints form one chain, in tree order
            origin = origin + np.einsum("nij,nj->ni", rot, translation[:, k])
            rot = rot @ quaternion_matrix(rotation[:, k])
        tip = next(j for j in self.fixed if j.child == FOOT_POINT)
        return origin + rot @ tip.xyz

    def to_xml(self) -> str:
        """The URDF document."""
        p = self.model.patient
        lines = [
            '<?xml version="1.0"?>',
            f"<!-- rehabplan: scaled leg of a {p.height_m:g} m, {p.mass_kg:g} kg "
            f"{Sex(p.sex).value} patient's {Side(p.side).value} leg; see rehabplan.export.urdf -->",
            "<!-- joint limits are the model's ranges of motion; effort and velocity are 0: the"
            " leg has no joint motors (the robot program's certificate holds its limits) -->",
            '<robot name="rehabplan_leg">',
        ]
        for name, rgba in COLOURS.items():
            lines.append(f'  <material name="{name}"><color rgba="{rgba}"/></material>')
        lines += [line for link in self.links for line in link_xml(link)]
        lines += [line for joint in self.joints for line in joint_xml(joint)]
        lines.append("</robot>")
        return "\n".join(lines) + "\n"


def _cylinder(start: np.ndarray, end: np.ndarray, radius_share: float) -> dict:
    d = np.asarray(end) - np.asarray(start)
    length = float(np.linalg.norm(d))
    return {
        "shape": f'<cylinder radius="{radius_share * length:.6g}" length="{length:.6g}"/>',
        "shape_xyz": 0.5 * (np.asarray(start) + np.asarray(end)),
        "shape_rpy": align_z(d),
    }


def build_urdf(model: LegModel, base_pose: BasePose) -> LegUrdf:
    """The URDF of ``model``'s leg with the robot base at ``base_pose``.

    Parameters
    ----------
    model : LegModel
        The patient's model (either side).
    base_pose : BasePose
        The robot base's pose in the pelvis frame.

    Returns
    -------
    LegUrdf
    """
    left = model.patient.side is Side.LEFT
    m = np.array([1.0, 1.0, -1.0]) if left else np.ones(3)
    axis_sign = -m if left else m  # revolute axes of the mirrored chain: -M n
    g = model.scaled.geometry
    inertia = model.scaled.inertia
    theta_range = -model.dof_ranges[3, ::-1]
    theta = np.linspace(theta_range[0], theta_range[1], 2001)
    shift = g.knee(theta)[:, :2]
    zero = np.zeros(3)
    ex, ey, ez = np.eye(3)
    # the held point in the foot frame, from the model's own foot point at the zero posture
    rest = model.pose(np.zeros((1, N_DOF)))
    held = model.foot_point(np.zeros((1, N_DOF)))[0] * m - rest.origin[0, 2]
    knee0 = g.knee(np.zeros(1))[0]
    dof_range = {name: tuple(model.dof_ranges[i]) for i, name in enumerate(DOF_NAMES)}

    def revolute(name: str, parent: str, child: str, xyz: np.ndarray, axis: np.ndarray) -> Joint:
        return Joint(name, "revolute", parent, child, xyz * m, zero, axis, dof_range[name])

    joints = (
        revolute("hip_flexion", ROOT, "hip_flexion_link", g.hip_centre, ez * axis_sign),
        revolute("hip_adduction", "hip_flexion_link", "hip_adduction_link", zero, ex * axis_sign),
        revolute("hip_internal_rotation", "hip_adduction_link", "femur", zero, ey * axis_sign),
        Joint(
            "knee_translation_x",
            "prismatic",
            "femur",
            "knee_translation_x_link",
            zero,
            zero,
            ex,
            (float(shift[:, 0].min()), float(shift[:, 0].max())),
        ),
        Joint(
            "knee_translation_y",
            "prismatic",
            "knee_translation_x_link",
            "knee_translation_y_link",
            zero,
            zero,
            ey,
            (float(shift[:, 1].min()), float(shift[:, 1].max())),
        ),
        revolute("knee_flexion", "knee_translation_y_link", "tibia", zero, -ez * axis_sign),
        revolute(
            "ankle_dorsiflexion", "tibia", "ankle_dorsiflexion_link", g.ankle_centre, ez * axis_sign
        ),
        revolute(
            "ankle_inversion",
            "ankle_dorsiflexion_link",
            "ankle_inversion_link",
            zero,
            ex * axis_sign,
        ),
        revolute("ankle_internal_rotation", "ankle_inversion_link", "foot", zero, ey * axis_sign),
        Joint("foot_point", "fixed", "foot", FOOT_POINT, held * m, zero, zero),
        Joint(
            "robot_base",
            "fixed",
            ROOT,
            BASE,
            np.asarray(base_pose.origin_m, dtype=float),
            rpy_of(base_pose.rotation),
            zero,
        ),
    )
    flip = np.diag(m)
    stature = model.patient.height_m
    segments = []
    for k, (name, start, end, share) in enumerate(
        (("femur", zero, knee0, THIGH_RADIUS), ("tibia", zero, g.ankle_centre, SHANK_RADIUS))
    ):
        segments.append(
            Link(
                name,
                float(inertia.mass[k]),
                inertia.com[k] * m,
                flip @ inertia.inertia[k] @ flip,
                **_cylinder(start * m, end * m, share),
                colour="skin",
            )
        )
    foot_length = float(np.linalg.norm(g.toe_tip - g.heel))
    segments.append(
        Link(
            "foot",
            float(inertia.mass[2]),
            inertia.com[2] * m,
            flip @ inertia.inertia[2] @ flip,
            shape=f'<box size="{foot_length:.6g} {FOOT_HEIGHT * foot_length:.6g} {FOOT_WIDTH * foot_length:.6g}"/>',
            shape_xyz=0.5 * (g.toe_tip + g.heel) * m,
            shape_rpy=zero,
            colour="skin",
        )
    )
    box = " ".join(f"{share * stature:.6g}" for share in PELVIS_BOX)
    links = (
        Link(
            ROOT,
            shape=f'<box size="{box}"/>',
            shape_xyz=np.array([0.5 * g.hip_centre[0], 0.5 * g.hip_centre[1], 0.0]),
            shape_rpy=zero,
        ),
        Link("hip_flexion_link"),
        Link("hip_adduction_link"),
        segments[0],
        Link("knee_translation_x_link"),
        Link("knee_translation_y_link"),
        segments[1],
        Link("ankle_dorsiflexion_link"),
        Link("ankle_inversion_link"),
        segments[2],
        Link(FOOT_POINT),
        Link(
            BASE,
            shape='<box size="0.2 0.2 0.1"/>',
            shape_xyz=np.array([0.0, 0.0, -0.05]),
            shape_rpy=zero,
            colour="robot",
        ),
    )
    return LegUrdf(model=model, links=links, joints=joints)
