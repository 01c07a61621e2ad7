"""Body-segment inertia parameters of an adult male (de Leva, 1996).

Source: P. de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia
parameters", Journal of Biomechanics 29(9):1223-1230, 1996, Table 4 (male
column). The values refer to joint centres: each segment runs from its
``proximal`` to its ``distal`` endpoint as named below; the head and trunk are
measured from their cranial end (vertex, cervicale), the limbs from the end
nearer the trunk.

===========  ===============  =======  ==========  =====================
segment      endpoints        mass     COM from    radii of gyration
                              fraction proximal    (sag, trans, long)
===========  ===============  =======  ==========  =====================
head         VERT -> CERV     0.0694   0.5002      0.303, 0.315, 0.261
trunk        CERV -> MIDH     0.4346   0.5138      0.328, 0.306, 0.169
upper arm    SJC -> EJC       0.0271   0.5772      0.285, 0.269, 0.158
forearm      EJC -> WJC       0.0162   0.4574      0.276, 0.265, 0.121
hand         WJC -> MET3      0.0061   0.7900      0.628, 0.513, 0.401
thigh        HJC -> KJC       0.1416   0.4095      0.329, 0.329, 0.149
shank        KJC -> SPHY      0.0433   0.4395      0.251, 0.246, 0.102
foot         HEEL -> TTIP     0.0137   0.4415      0.257, 0.245, 0.124
===========  ===============  =======  ==========  =====================

The head includes the neck (it is cut at the cervicale, C7). Limbs count twice;
the fractions sum to 1. Radii are fractions of the segment length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segment:
    """Inertia parameters of one body segment, as fractions.

    Attributes:
        name: segment name, as in ``DE_LEVA_MALE``.
        mass_fraction: segment mass over total body mass.
        com_fraction: COM distance from the proximal endpoint over segment length.
        radii_fraction: radii of gyration about the sagittal, transverse and
            longitudinal axes, over segment length.
        cranial_first: True when the proximal endpoint is the cranial one (head,
            trunk), so a skeleton bone growing up from the pelvis runs distal to
            proximal.
    """

    name: str
    mass_fraction: float
    com_fraction: float
    radii_fraction: tuple[float, float, float]
    cranial_first: bool = False

    @property
    def count(self) -> int:
        """How many of this segment a body has (2 for limbs)."""
        return 1 if self.name in ("head", "trunk") else 2


DE_LEVA_MALE: dict[str, Segment] = {
    s.name: s
    for s in (
        Segment("head", 0.0694, 0.5002, (0.303, 0.315, 0.261), cranial_first=True),
        Segment("trunk", 0.4346, 0.5138, (0.328, 0.306, 0.169), cranial_first=True),
        Segment("upper_arm", 0.0271, 0.5772, (0.285, 0.269, 0.158)),
        Segment("forearm", 0.0162, 0.4574, (0.276, 0.265, 0.121)),
        Segment("hand", 0.0061, 0.7900, (0.628, 0.513, 0.401)),
        Segment("thigh", 0.1416, 0.4095, (0.329, 0.329, 0.149)),
        Segment("shank", 0.0433, 0.4395, (0.251, 0.246, 0.102)),
        Segment("foot", 0.0137, 0.4415, (0.257, 0.245, 0.124)),
    )
}

#: Ankle height over stature (Drillis and Contini, 1966, as tabulated in D. A.
#: Winter, "Biomechanics and Motor Control of Human Movement", Fig. 4.1).
ANKLE_HEIGHT_FRACTION = 0.039


def rod_inertia(mass_kg: float, axis_m: np.ndarray, radii_m: tuple[float, float]) -> np.ndarray:
    """Rotational inertia (3, 3) about the COM of an axially symmetric segment.

    Args:
        mass_kg: segment mass.
        axis_m: (3,) segment direction (any length; zero gives an isotropic
            inertia with the transverse radius).
        radii_m: radius of gyration (m) about axes perpendicular to the segment,
            and about the segment axis.
    """
    r_perp, r_long = radii_m
    norm = np.linalg.norm(axis_m)
    if norm < 1e-12:
        return np.eye(3) * mass_kg * r_perp**2
    u = np.asarray(axis_m, dtype=float) / norm
    along = np.outer(u, u)
    return mass_kg * (r_perp**2 * (np.eye(3) - along) + r_long**2 * along)
