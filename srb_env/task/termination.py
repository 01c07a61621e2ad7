"""Episode termination (supplement, "Episode termination condition").

An episode terminates when

* the COM height above the terrain under it, y, leaves the range
  ``min(0.7 * y_hat, 0.2) < y < 2.0`` m, y_hat the reference COM height at the current
  phase. This is the supplement's formula as printed. Its lower bound is ``min``, so for
  any reference higher than 0.29 m (all clips here: y_hat >= 0.62 m) it is simply 0.2 m;
  a ``max`` (0.7 y_hat, about 0.6 m for walking) would read as "too low to track", but we
  implement what is written and let the tilt rule catch falls; or
* the SRB's up axis (its body z axis, the paper's y axis) is tilted more than 70 degrees
  from world z.

The supplement's 3 s episode limit is a time limit, hence a *truncation* (the state is
not terminal); the env applies it, see ``SRBTrackEnv``.
"""

from __future__ import annotations

import math

from numba.extending import register_jitable

#: Supplement: fraction of the reference COM height in the lower bound's ``min``.
REFERENCE_HEIGHT_FRACTION = 0.7
#: Supplement: the second argument of the lower bound's ``min`` (m).
MIN_HEIGHT_M = 0.2
#: Supplement: upper bound of the COM height (m).
MAX_HEIGHT_M = 2.0
#: Supplement: largest tilt of the SRB up axis from vertical (degrees).
MAX_TILT_DEG = 70.0


#: What :func:`termination_code` returns, by code (0: the episode goes on).
TERMINATION_REASONS = (None, "com_too_low", "com_too_high", "tilted")


@register_jitable
def height_bounds_m(ref_height_m: float) -> tuple[float, float]:
    """(low, high) open interval of valid COM heights (m) for reference height y_hat (m)."""
    return min(REFERENCE_HEIGHT_FRACTION * ref_height_m, MIN_HEIGHT_M), MAX_HEIGHT_M


@register_jitable
def termination_code(height_m: float, ref_height_m: float, up_z: float) -> int:
    """Why the episode ends now, as an index into :data:`TERMINATION_REASONS` (0: it
    does not).

    Plain Python that numba compiles inside a kernel that calls it (``register_jitable``):
    the env's Python step runs it interpreted (nothing to compile on the default path),
    the compiled env step (:mod:`srb_env.envs.compiled_step`) compiles it in, so both
    use this one rule.

    Args:
        height_m: y, COM height above the terrain under it (m).
        ref_height_m: y_hat, reference COM height (m).
        up_z: world z component of the SRB's body z axis (cosine of its tilt), R[2, 2].
    """
    low, high = height_bounds_m(ref_height_m)
    if not height_m > low:  # also catches NaN
        return 1
    if not height_m < high:
        return 2
    if not up_z > math.cos(math.radians(MAX_TILT_DEG)):
        return 3
    return 0


def termination_reason(height_m: float, ref_height_m: float, up_z: float) -> str | None:
    """Why the episode ends now ("com_too_low", "com_too_high", "tilted"), or None
    (:func:`termination_code`'s arguments)."""
    return TERMINATION_REASONS[termination_code(height_m, ref_height_m, up_z)]
