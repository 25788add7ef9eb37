"""URDF's elements, a joint and a link, and their XML (:meth:`rehabplan.export.urdf.LegUrdf.to_xml`)."""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np


@dataclass(frozen=True)
class Joint:
    """One URDF joint.

    Attributes
    ----------
    name, kind, parent, child : str
        Joint name, ``revolute``/``prismatic``/``fixed``, parent and child link.
    xyz : numpy.ndarray
        (3,) child frame origin in the parent frame at zero position (m).
    rpy : numpy.ndarray
        (3,) its roll, pitch, yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (rad).
    axis : numpy.ndarray
        (3,) unit axis in the joint frame.
    limits : tuple[float, float]
        Lower and upper position (rad or m).
    """

    name: str
    kind: str
    parent: str
    child: str
    xyz: np.ndarray
    rpy: np.ndarray
    axis: np.ndarray
    limits: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Link:
    """One URDF link: inertia (none for the massless links of a ball joint) and one shape.

    Attributes
    ----------
    name : str
    mass_kg : float or None
    com_m : numpy.ndarray or None
        (3,) centre of mass in the link frame (m).
    inertia_kg_m2 : numpy.ndarray or None
        (3, 3) inertia about the centre of mass, link axes.
    shape : str or None
        URDF geometry element, e.g. ``<cylinder radius=".." length=".."/>``.
    shape_xyz, shape_rpy : numpy.ndarray or None
        (3,) the shape's origin in the link frame (m, rad).
    colour : str
        Material name.
    """

    name: str
    mass_kg: float | None = None
    com_m: np.ndarray | None = None
    inertia_kg_m2: np.ndarray | None = None
    shape: str | None = None
    shape_xyz: np.ndarray | None = None
    shape_rpy: np.ndarray | None = None
    colour: str = "bone"


COLOURS = {"bone": "0.93 0.88 0.78 1", "skin": "0.86 0.67 0.55 1", "robot": "0.2 0.4 0.8 1"}
"""Materials of the shapes (RGBA)."""


def vector_text(values: np.ndarray) -> str:
    """Numbers as URDF writes them: space-separated, 17 significant digits."""
    return " ".join(f"{float(v):.17g}" for v in values)


def link_xml(link: Link) -> list[str]:
    """The ``<link>`` element's lines."""
    out = [f"  <link name={quoteattr(link.name)}>"]
    i = link.inertia_kg_m2
    if link.mass_kg is not None and link.com_m is not None and i is not None:
        out += [
            "    <inertial>",
            f'      <origin xyz="{vector_text(link.com_m)}" rpy="0 0 0"/>',
            f'      <mass value="{link.mass_kg:.17g}"/>',
            f'      <inertia ixx="{i[0, 0]:.17g}" ixy="{i[0, 1]:.17g}" ixz="{i[0, 2]:.17g}" '
            f'iyy="{i[1, 1]:.17g}" iyz="{i[1, 2]:.17g}" izz="{i[2, 2]:.17g}"/>',
            "    </inertial>",
        ]
    if link.shape is not None and link.shape_xyz is not None and link.shape_rpy is not None:
        origin = (
            f'<origin xyz="{vector_text(link.shape_xyz)}" rpy="{vector_text(link.shape_rpy)}"/>'
        )
        for element in ("visual", "collision"):
            out.append(f"    <{element}>{origin}<geometry>{link.shape}</geometry>")
            if element == "visual":
                out.append(f'      <material name="{link.colour}"/>')
            out.append(f"    </{element}>")
    out.append("  </link>")
    return out


def joint_xml(joint: Joint) -> list[str]:
    """The ``<joint>`` element's lines."""
    out = [
        f'  <joint name="{joint.name}" type="{joint.kind}">',
        f'    <parent link="{joint.parent}"/>',
        f'    <child link="{joint.child}"/>',
        f'    <origin xyz="{vector_text(joint.xyz)}" rpy="{vector_text(joint.rpy)}"/>',
    ]
    if joint.kind != "fixed":
        low, high = joint.limits
        out += [
            f'    <axis xyz="{vector_text(joint.axis)}"/>',
            f'    <limit lower="{low:.17g}" upper="{high:.17g}" effort="0" velocity="0"/>',
        ]
    out.append("  </joint>")
    return out
