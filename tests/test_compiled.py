"""srb_env.compiled: kernels without their Python wrapper, one signature, specialise."""

import gymnasium as gym
import numpy as np
import pytest
from numba import njit
from numba.core.dispatcher import Dispatcher

from srb_env import compiled, spatial
from srb_env.sim import feet


@njit  # not cached: compiled in each run, so it asks for mat3_mul and mat3_vec
def _products(a, b, v):
    """mat3_mul and mat3_vec called from a kernel on C, F (transposed) and read-only
    arrays."""
    return spatial.mat3_mul(a, b.T), spatial.mat3_mul(a.T, b), spatial.mat3_vec(a, v)


def test_an_inner_kernel_called_from_python_runs_its_twin_with_the_same_results():
    rng = np.random.default_rng(0)
    a, b, v = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=3)
    b.flags.writeable = False
    in_kernel = _products(a, b, v)
    from_python = (spatial.mat3_mul(a, b.T), spatial.mat3_mul(a.T, b), spatial.mat3_vec(a, v))
    for got, want in zip(from_python, in_kernel, strict=True):
        np.testing.assert_array_equal(got, want)  # the same code: bit for bit
    np.testing.assert_allclose(in_kernel[0], a @ b.T, rtol=1e-14)
    assert isinstance(spatial.mat3_mul.twin, Dispatcher)


def test_a_signature_kernel_compiles_once_for_every_layout_and_mutability():
    """Called with C, F and read-only arrays (as the env does), one compile each."""
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    a.flags.writeable = False
    _products(a, b, np.ones(3))
    _products(b, a, np.ones(3))
    assert len(spatial.mat3_mul.overloads) == 1
    assert len(spatial.mat3_vec.overloads) == 1


def test_the_env_compiles_one_version_of_each_signature_kernel():
    before = len(feet.place_contact_points.overloads)
    env = gym.make("SRBTrack-Walk-v0", terrain={"kind": "heightfield"})
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
    for kernel in (spatial.mat3_mul, spatial.mat3_vec, feet.foot_points_xy):
        # (none when every caller came from numba's cache, their code linked in)
        assert len(kernel.overloads) <= 1, kernel.py_func.__qualname__
    # reset passes the substep's types: one version for both (if not compiled before)
    assert len(feet.place_contact_points.overloads) - before <= 1


def test_specialise_refuses_an_inner_kernel():
    with pytest.raises(TypeError, match="mat3_mul is an inner_kernel"):
        compiled.specialise(spatial.mat3_mul, np.eye(3), np.eye(3))


def test_the_reference_state_template_has_the_types_of_a_played_state():
    """The task's kernels are bound against ``ReferenceClock.state_template`` (so that
    binding compiles none of the reference's kernels): its numba type must be that of
    every state ``at`` plays, or the bound kernels would refuse the real ones."""
    import numba

    clock = gym.make("SRBTrack-Walk-v0").unwrapped.simulation.clock
    template = numba.typeof(clock.state_template())
    for tau_s in (0.0, 0.37, 5.3 * clock.period_s):
        assert numba.typeof(clock.at(tau_s)) == template
