"""Compiled kernels bound to fixed argument types, for calls made thousands of times a second.

numba's dispatcher works out the types of every argument on every call; for a record
(a NamedTuple of arrays) that costs about 0.2 us per field, more than many kernels take
to run. The simulation calls its kernels with records whose types never change between
configurations, so it binds each kernel once to those types with :func:`specialise` and
calls the machine code directly. A kernel not in numba's cache compiles here, announced
with a message and a progress bar (:func:`srb_env.kernel_warmup.announce_compiles`).

Kernels that only other kernels call are declared with :func:`inner_kernel`: numba then
compiles them without the Python wrapper it otherwise builds for every kernel (the
unboxing of each argument and boxing of the result, lowered, optimised and compiled to
machine code each time: about a fifth of a cold start's compile). Called from Python
(tests, tools), such a kernel runs a twin of itself compiled with the wrapper.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any, TypeVar

import numba
from numba.core.dispatcher import Dispatcher
from numba.core.registry import CPUDispatcher
from numba.core.typing import Signature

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
    if isinstance(kernel, _InnerDispatcher):
        raise TypeError(
            f"specialise needs a kernel compiled with its Python wrapper; "
            f"{kernel.py_func.__qualname__} is an inner_kernel (called from kernels only)"
        )
    if kernel in DEFERRED:
        return kernel
    signature = tuple(numba.typeof(arg) for arg in example_args)
    with announce_compiles(kernel):
        return kernel.compile(signature)


_Function = TypeVar("_Function", bound=Callable[..., Any])

#: The twin's name suffix: its own files in numba's cache (named by the qualified name).
_TWIN_SUFFIX = "__from_python"


class _InnerDispatcher(CPUDispatcher):
    """numba's dispatcher for a kernel compiled without its Python (and C) wrapper; a
    call from Python goes to :attr:`twin`."""

    _twin: Dispatcher | None = None
    #: The one signature compiled (every call converts to it), or None: one per call's types.
    signature: Signature | None = None

    @property
    def twin(self) -> Dispatcher:
        """The same function as an ordinary cached kernel (with its wrapper), made at the
        first call from Python."""
        if self._twin is None:
            fn = self.py_func
            copy = types.FunctionType(
                fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__
            )
            copy.__qualname__ = fn.__qualname__ + _TWIN_SUFFIX
            copy.__module__, copy.__doc__ = fn.__module__, fn.__doc__
            self._twin = numba.njit(cache=True)(copy)
        return self._twin

    def get_call_template(self, args: tuple, kws: dict) -> tuple:
        # (numba asks this when typing a call from a kernel.) With a signature, compile
        # that one and no other: numba then converts each call's arguments to it.
        if self.signature is not None and self._can_compile:
            self.compile(self.signature)
            self.disable_compile()
        return super().get_call_template(args, kws)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        # numba's own call would run the missing wrapper (a crash); compiled callers
        # never come here (they are typed against the dispatcher and link its code).
        return self.twin(*args, **kwargs)


def inner_kernel(
    fn: _Function | None = None, *, signature: Signature | None = None
) -> _Function | Callable[[_Function], _Function]:
    """``numba.njit(cache=True)`` for a kernel that other kernels call: compiled without
    the Python wrapper where a kernel calls it; a call from Python compiles (once, cached)
    and runs a twin with the wrapper. Not for :func:`specialise`.

    ``signature`` (numba types, e.g. ``float64[:, ::1](readonly 2-d A arrays)``): compile
    only that, at the first call from a kernel, where numba would compile one version per
    argument layout, mutability or literal it is called with (each a compile of its own).
    Use it with "A" layouts and read-only inputs, which every array converts to.
    """
    if fn is None:
        return lambda f: inner_kernel(f, signature=signature)
    if numba.config.DISABLE_JIT:
        return fn
    options = {
        "nopython": True,
        "boundscheck": None,
        "no_cpython_wrapper": True,
        "no_cfunc_wrapper": True,
    }
    kernel = _InnerDispatcher(py_func=fn, locals={}, targetoptions=options)
    kernel.enable_caching()
    kernel.signature = signature
    return kernel
