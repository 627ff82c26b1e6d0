"""Nominal parameters of the MyBot arm (paper Table I) and the inertia correction we apply.

Table I gives, for each of the seven links, its length, the distance from the joint to the
centre of mass, its mass and a full 3x3 inertia tensor. The tensors of links 4-7 are not
physically possible: their principal moments (eigenvalues) break the triangle inequality
A + B >= C that every rigid body satisfies, and MuJoCo refuses them.

Correction (the smallest one MuJoCo accepts): keep the principal axes, and move the principal
moments (A <= B <= C) to their Euclidean projection onto the plane A + B = C, i.e.
A += d, B += d, C -= d with d = (C - A - B) / 3, times (1 + 1e-6) so the inequality holds
strictly. The trace drops by d; every corrected tensor differs from Table I's by 1.73 % in
Frobenius norm. Principal moments in kg m^2, before -> after:

======  =================================  =================================
link    Table I (A, B, C)                  corrected (A, B, C)
======  =================================  =================================
4 ELY   0.0089150, 0.0450000, 0.0560850    0.0096383, 0.0457233, 0.0553617
5 WRZ   0.0071320, 0.0360000, 0.0448680    0.0077107, 0.0365786, 0.0442893
6 WRY   0.0053490, 0.0270000, 0.0336510    0.0057830, 0.0274340, 0.0332170
7 WRX   0.0053490, 0.0270000, 0.0336510    0.0057830, 0.0274340, 0.0332170
======  =================================  =================================

Links 1-3 are physical and used exactly as printed. ``assets/mybot_arm.xml`` carries the
corrected tensors (10 decimals); ``tests/env/test_model.py`` checks the two agree.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = ("SHY", "SHX", "SHZ", "ELY", "WRZ", "WRY", "WRX")
"""Joint order of Table I: shoulder y, x, z; elbow y; wrist z, y, x (axis = last letter)."""

LINK_LENGTHS = np.array([0.1, 0.0, 0.2, 0.0, 0.2, 0.0, 0.05])
"""Length of each link in m (Table I)."""

COM_DISTANCES = np.array([0.05, 0.0, 0.1, 0.0, 0.1, 0.0, 0.05])
"""Distance from each joint to its link's centre of mass in m (Table I, in brackets)."""

MASSES = np.array([1.0, 0.8, 1.0, 0.5, 0.5, 0.3, 0.2])
"""Link masses in kg (Table I)."""


def _symmetric(diagonal: tuple[float, float, float], off_diagonal: float) -> np.ndarray:
    tensor = np.full((3, 3), off_diagonal)
    np.fill_diagonal(tensor, diagonal)
    return tensor


TABLE_I_INERTIAS = np.array(
    [
        _symmetric((0.1, 0.05, 0.1), 0.01),
        _symmetric((0.03, 0.08, 0.08), 0.005),
        _symmetric((0.15, 0.15, 0.05), 0.01),
        _symmetric((0.05, 0.01, 0.05), 0.005),
        _symmetric((0.04, 0.04, 0.008), 0.004),
        _symmetric((0.03, 0.006, 0.03), 0.003),
        _symmetric((0.006, 0.03, 0.03), 0.003),
    ]
)
"""Inertia tensors about each link's centre of mass in kg m^2, as printed in Table I."""

JOINT_RANGES = np.array(
    [
        [-3.1, 1.0],  # SHY: flexion (negative, arm forward) to extension
        [-0.5, 3.1],  # SHX: adduction to abduction (+y is away from the torso)
        [-1.6, 1.6],  # SHZ: humeral rotation
        [-2.6, 0.0],  # ELY: the paper's only limit, q4 <= 0 (the elbow cannot bend backward)
        [-2.0, 2.0],  # WRZ: forearm pronation / supination
        [-2.6, 2.6],  # WRY: wrist flexion / extension (wide: the paper's target needs ~2.4 rad)
        [-1.6, 1.6],  # WRX: wrist deviation
    ]
)
"""Joint ranges in rad. The paper gives only q4 <= 0; the rest are our wide human-like choice."""

TRIANGLE_MARGIN = 1e-6
"""Relative margin by which the corrected moments satisfy A + B > C strictly."""


def principal_moments(tensor: np.ndarray) -> np.ndarray:
    """Return the principal moments of an inertia tensor, ascending."""
    return np.linalg.eigvalsh(tensor)


def is_physical(tensor: np.ndarray) -> bool:
    """Whether the principal moments are positive and satisfy A + B >= C."""
    a, b, c = principal_moments(tensor)
    return bool(a > 0 and a + b >= c)


def correct_inertia(tensor: np.ndarray) -> np.ndarray:
    """Return the closest physical tensor with the same principal axes (see module docstring).

    A tensor that is already physical is returned unchanged.
    """
    moments, axes = np.linalg.eigh(tensor)
    deficit = moments[2] - moments[0] - moments[1]
    if deficit <= 0:
        return tensor.copy()
    shift = deficit / 3 * (1 + TRIANGLE_MARGIN)
    corrected = moments + np.array([shift, shift, -shift])
    return axes @ np.diag(corrected) @ axes.T


MODEL_INERTIAS = np.array([correct_inertia(tensor) for tensor in TABLE_I_INERTIAS])
"""The inertia tensors the MJCF model uses: Table I's, corrected where unphysical."""
