"""MMIK: full-body motion from SRB rollouts (supplement sections 3, 4 and 6.3).

``reference_rollout`` makes an SRB rollout that follows the reference; ``compute_deltas``
gives the per-phase deltas of eq. 6-8 from a baseline rollout; ``retarget`` solves
eq. 9 for every output frame; ``quality_report`` measures the result. The ``mmik``
command (``mmik.cli``) wraps them. Does not import the simulator.
"""

from mmik.deltas import Deltas, compute_deltas, load_deltas, save_deltas
from mmik.identity import RolloutMismatchError, load_rollout_motion
from mmik.quality import quality_report
from mmik.reference_rollout import reference_rollout
from mmik.retarget import RetargetResult, retarget
from mmik.solver import MMIKSolver, MMIKWeights, SolverParams

__all__ = [
    "Deltas",
    "MMIKSolver",
    "MMIKWeights",
    "RetargetResult",
    "RolloutMismatchError",
    "SolverParams",
    "compute_deltas",
    "load_deltas",
    "load_rollout_motion",
    "quality_report",
    "reference_rollout",
    "retarget",
    "save_deltas",
]
