"""URDF of the pseudo-rigid-body soft arm (the one model: Pinocchio is built from it).

Planar arm: N links joined by revolute joints about z (the plane normal); joint i
sits at the base of link i, q_i is the angle of link i relative to link i-1.
Spatial arm: at the base of every segment two orthogonal revolute joints, both normal
to the link (local x): yaw about local z (the rest-frame vertical) and pitch about
local y (the horizontal link normal). ``joint_order`` says which comes first. The
paper's DH rows (Sec. V) contain a typo and leave this open; see README.

Links are uniform thin rods along local x: mass m, COM at l/2, inertia m l²/12 about
the two axes normal to the rod, 0 about the rod. Units: m, kg, kg·m².
"""
from __future__ import annotations

AXES = {'yaw': '0 0 1', 'pitch': '0 1 0', 'planar': '0 0 1'}


def joint_axes(arm_type: str, joint_order: str) -> list[str]:
    """Axis names of the joints of one segment, base to tip."""
    if arm_type == 'planar':
        return ['planar']
    return ['pitch', 'yaw'] if joint_order == 'pitch_first' else ['yaw', 'pitch']


def joint_names(arm_type: str, n_links: int, joint_order: str = 'pitch_first') -> list[str]:
    """Joint names in model order: ``joint_<i>`` (planar), ``joint_<i>_<axis>`` (spatial)."""
    axes = joint_axes(arm_type, joint_order)
    if arm_type == 'planar':
        return [f'joint_{i}' for i in range(n_links)]
    return [f'joint_{i}_{a}' for i in range(n_links) for a in axes]


def _inertial(mass: float, length: float, iota: float = 1.0) -> str:
    i_rod = mass * length ** 2 / 12.0
    if iota != 1.0:                      # ι m l²/12 about the centre (arm.link_inertia)
        i_rod *= iota
    return (f'<inertial><origin xyz="{length / 2!r} 0 0" rpy="0 0 0"/><mass value="{mass!r}"/>'
            f'<inertia ixx="0" ixy="0" ixz="0" iyy="{i_rod!r}" iyz="0" izz="{i_rod!r}"/>'
            '</inertial>')


def _visual(length: float, radius: float) -> str:
    # cylinder along local x (URDF cylinders are along z: rotate by pi/2 about y)
    return (f'<visual><origin xyz="{length / 2!r} 0 0" rpy="0 1.5707963267948966 0"/>'
            f'<geometry><cylinder length="{length!r}" radius="{radius!r}"/></geometry>'
            '</visual>')


def arm_urdf(arm_type: str, n_links: int, link_length: float, link_mass: float,
             joint_order: str = 'pitch_first', radius: float = 0.01, iota: float = 1.0) -> str:
    """URDF string of the arm; the tip is the fixed frame ``tip`` at the end of the last link;
    ``iota``: the links' inertia about their centre in units of m l²/12."""
    axes = joint_axes(arm_type, joint_order)
    names = joint_names(arm_type, n_links, joint_order)
    # the root link is the 'base' frame of the topic contract (soft_arm_sim.io.topics.BASE_FRAME)
    parts = [f'<?xml version="1.0"?>\n<robot name="soft_arm_{arm_type}">', '<link name="base"/>']
    parent = 'base'
    j = 0
    for i in range(n_links):
        for a_idx, _axis in enumerate(axes):
            last = a_idx == len(axes) - 1
            child = f'link_{i}' if last else f'link_{i}_{axes[a_idx]}'
            offset = link_length if (i > 0 and a_idx == 0) else 0.0
            parts.append(
                f'<joint name="{names[j]}" type="revolute"><parent link="{parent}"/>'
                f'<child link="{child}"/><origin xyz="{offset!r} 0 0" rpy="0 0 0"/>'
                f'<axis xyz="{AXES[axes[a_idx]]}"/>'
                '<limit lower="-3.141592653589793" upper="3.141592653589793" effort="1000" '
                'velocity="1000"/></joint>')
            body = (_inertial(link_mass, link_length, iota) + _visual(link_length, radius)) if last else ''
            parts.append(f'<link name="{child}">{body}</link>')
            parent = child
            j += 1
    parts.append(f'<joint name="tip_joint" type="fixed"><parent link="{parent}"/><child link="tip"/>'
                 f'<origin xyz="{link_length!r} 0 0" rpy="0 0 0"/></joint>')
    parts.append('<link name="tip"/>')
    parts.append('</robot>')
    return '\n'.join(parts) + '\n'
