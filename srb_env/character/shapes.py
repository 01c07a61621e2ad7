"""Mass properties of solid primitive shapes with uniform density.

Each function returns the rotational inertia (3, 3) in kg m^2 about the shape's
centre, in the shape's own frame (capsule and cylinder axes along local z).
"""

from __future__ import annotations

import numpy as np


def sphere_inertia(mass_kg: float, radius_m: float) -> np.ndarray:
    """Solid sphere: 2/5 m r^2 on the diagonal."""
    return np.eye(3) * (0.4 * mass_kg * radius_m**2)


def box_inertia(mass_kg: float, size_m: np.ndarray) -> np.ndarray:
    """Solid box of edge lengths ``size_m`` (3,): m/12 (b^2 + c^2) on each axis."""
    a2, b2, c2 = np.asarray(size_m, dtype=float) ** 2
    return np.diag([b2 + c2, a2 + c2, a2 + b2]) * (mass_kg / 12.0)


def capsule_inertia(mass_kg: float, radius_m: float, length_m: float) -> np.ndarray:
    """Solid capsule: a cylinder of ``length_m`` along z capped by two hemispheres.

    The mass is split between cylinder and caps by volume; each cap's inertia about
    the capsule centre uses the hemisphere's own centroid (3r/8 from its flat face)
    and the parallel-axis theorem.
    """
    r, h = radius_m, length_m
    v_cyl = np.pi * r**2 * h
    v_caps = 4.0 / 3.0 * np.pi * r**3
    m_cyl = mass_kg * v_cyl / (v_cyl + v_caps)
    m_cap = 0.5 * (mass_kg - m_cyl)  # each hemisphere
    i_axial = 0.5 * m_cyl * r**2 + 2 * (0.4 * m_cap * r**2)
    # Hemisphere about its centroid (transverse): 83/320 m r^2; centroid at h/2 + 3r/8.
    d = 0.5 * h + 3.0 * r / 8.0
    i_trans = m_cyl * (3 * r**2 + h**2) / 12.0 + 2 * (83.0 / 320.0 * m_cap * r**2 + m_cap * d**2)
    return np.diag([i_trans, i_trans, i_axial])


def cylinder_inertia(mass_kg: float, radius_m: float, length_m: float) -> np.ndarray:
    """Solid cylinder of ``length_m`` along z."""
    i_trans = mass_kg * (3 * radius_m**2 + length_m**2) / 12.0
    return np.diag([i_trans, i_trans, 0.5 * mass_kg * radius_m**2])


def box_edges_of_inertia(mass_kg: float, inertia_kgm2: np.ndarray) -> np.ndarray:
    """(3,) edge lengths (m) of the uniform box with this mass and diagonal inertia.

    The inverse of ``box_inertia``: ``a^2 = 6 (I_yy + I_zz - I_xx) / m`` and so on, from
    the diagonal (the SRB frame is close to principal); negative squares (non-physical
    inertia) clip to zero.
    """
    diag = np.diag(np.asarray(inertia_kgm2, dtype=float))
    squares = 6.0 / mass_kg * (diag.sum() - 2.0 * diag)
    return np.sqrt(np.maximum(squares, 0.0))
