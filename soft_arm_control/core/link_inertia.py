"""The link's rotational inertia about its centre of mass as an unknown of its own (no ROS).

The identification's ``links`` group scales each link's nominal dynamic parameters
π_l = (m, m c, I) together (Pinocchio's order: mass, first moment, inertia about the
joint frame): a denser link of the same shape. A link whose mass sits elsewhere along it
— a rod of one element per link lumps half of it at either end, m l²/4 about the centre
instead of m l²/12 (docs/plants.md) — is not of that family. The ``inertia`` group adds
one scale ι_l of the rotational inertia about the centre of mass, I_c:

    π_l(ρ, ι) = ρ_l (π_l − π_l^c) + ι_l π_l^c,   π_l^c = (0, 0, I_c of the nominal link),

(mass, first moment and the parallel-axis part m S(c)ᵀS(c) scaled by ρ; I_c by ι). The
rows stay linear in (ρ, ι). Physically consistent for any ρ, ι > 0 (the bounds keep
them so): the mass is positive and a positive multiple of a valid I_c is valid (positive
definite, triangle inequalities). With ``inertia`` not identified the ``links`` column
is π_l as before.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from soft_arm_sim.arm.arm_model import ArmModel


def centroidal_params(arm: ArmModel) -> np.ndarray:
    """π_l^c of every link (L × 10): the nominal I_c in the inertia slots of π_l
    (Pinocchio's order I_xx, I_xy, I_yy, I_xz, I_yz, I_zz), zeros elsewhere."""
    out = np.zeros((arm.n_links, 10))
    for l, pi in enumerate(arm.link_params):
        Ic = pin.Inertia.FromDynamicParameters(pi).inertia          # about the COM, kg·m²
        out[l, 4:] = (Ic[0, 0], Ic[0, 1], Ic[1, 1], Ic[0, 2], Ic[1, 2], Ic[2, 2])
    return out


def set_link_inertia(arm: ArmModel, rho: np.ndarray, iota: np.ndarray,
                     centroidal: np.ndarray) -> None:
    """Put π_l(ρ, ι) of the module doc into ``arm``'s model in place (ρ, ι: one per link
    or one for all, positive)."""
    L = arm.n_links
    rho, iota = (np.broadcast_to(np.asarray(a, dtype=float), (L,)) for a in (rho, iota))
    if not (np.all(rho > 0) and np.all(iota > 0)):
        raise ValueError(f'link scales must be positive, got {rho}, {iota}')
    for l, j in enumerate(arm.link_joints):
        pi = rho[l] * (arm.link_params[l] - centroidal[l]) + iota[l] * centroidal[l]
        arm.model.inertias[j] = pin.Inertia.FromDynamicParameters(pi)
