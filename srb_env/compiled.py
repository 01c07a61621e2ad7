"""Compiled kernels bound to fixed argument types, for calls made thousands of times a second.

numba's dispatcher works out the types of every argument on every call; for a record
(a NamedTuple of arrays) that costs about 0.2 us per field, more than many kernels take
to run. The simulation calls its kernels with records whose types never change between
configurations, so it binds each kernel once to those types with :func:`specialise` and
calls the machine code directly. A kernel not in numba's cache compiles here, announced
with a message and a progress bar (:func:`srb_env.kernel_warmup.announce_compiles`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
from numba.core.dispatcher import Dispatcher

from srb_env.kernel_warmup import announce_compiles

#: Kernels :func:`specialise` hands back unbound and uncompiled (numba would compile
#: them at their first call). Only the start-up compile's helper process fills it, to
#: compile the other kernels meanwhile (:mod:`srb_env.kernel_warmup`).
DEFERRED: set[Dispatcher] = set()


def specialise(kernel: Dispatcher, *example_args: Any) -> Callable[..., Any]:
    """``kernel`` compiled (announced) or loaded from numba's cache for the types of
    ``example_args``, as a callable that skips the per-call type dispatch.

    The callable must be given arguments of exactly those types (same dtypes, ranks,
    layouts and record types); a mismatched argument raises TypeError when it is
    unboxed. Build the example arguments from the same records the calls will use.
    """
    if not isinstance(kernel, Dispatcher):
        raise TypeError(f"specialise needs a numba @njit function, got {kernel!r}")
    if kernel in DEFERRED:
        return kernel
    signature = tuple(numba.typeof(arg) for arg in example_args)
    with announce_compiles(kernel):
        return kernel.compile(signature)
