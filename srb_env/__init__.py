"""srb_env: single-rigid-body tracking of reference motions (Kwon et al., SIGGRAPH Asia 2023).

Importing the package registers the Gymnasium ids ``SRBTrack-Walk-v0``,
``SRBTrack-Run-v0``, ``SRBTrack-Jump-v0`` and ``SRBTrack-v0`` (see :mod:`srb_env.envs`),
and compiles the numba kernels if they may not be cached (:mod:`srb_env.kernel_warmup`).
"""

from srb_env.envs.registration import register_envs
from srb_env.kernel_warmup import ensure_compiled

register_envs()
ensure_compiled()  # a fresh install compiles its kernels here, with a progress line
