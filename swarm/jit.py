"""Laws written once, run by the interpreter or compiled by numba.

Every law of the core is ONE plain Python function on floats (one robot) or on the rows of arrays, marked ``@law``
(``@inlined_law`` for the few that numba should copy into the calling kernel). The interpreter runs it as it is (a
distributed agent does, without importing numba); a ``@kernel`` (a loop over robots and ticks, e.g. the simulator's)
is compiled by numba on its first call when numba is installed and ``SWARM_JIT`` is not ``0``, and the laws it calls
are then compiled into it from the very same source (``numba.extending.register_jitable``). Without numba, or with
``SWARM_JIT=0``, a kernel runs interpreted: the same numbers, slowly.

Compiled and interpreted float arithmetic agree to the bit because the laws use only +, -, *, /, sqrt (IEEE
exact-rounded in both), and sin, cos, atan2, pow and fmod, which both take from the C library of the process
(``sin_cos``: its sincos, compiled): numba is used with fastmath off (no FMA contraction, no reassociation), without
Intel SVML (no vector math library), and no law calls ``math.hypot`` (CPython has its own). ``tests/test_jit.py``
checks it.

Compiled kernels are cached on disk (``cache=True``) in a folder named after a hash of the core's sources, so a
change to any law (not just to the kernel's own file, which is all numba's cache looks at) compiles afresh.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib
import math
import os
import types
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, Generic, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")
F = TypeVar("F", bound=Callable[..., Any])

_LAWS: list[tuple[Callable[..., Any], str]] = []
_state: dict[str, Any] = {"numba": None, "tried": False}


def law(fn: F) -> F:
    """Mark ``fn`` as a law: returned unchanged, and compiled into any kernel that calls it."""
    return _register(fn, "never")


def inlined_law(fn: F) -> F:
    """A law that numba copies into each kernel that calls it: a kernel's hot call whose arguments are many
    tuples (``observer_update``, ``robot_input``), which the call would pass through memory."""
    return _register(fn, "always")


def _register(fn: F, inline: str) -> F:
    _LAWS.append((fn, inline))
    if _state["numba"] is not None:
        _state["numba"].extending.register_jitable(inline=inline)(fn)
    return fn


def _source_hash() -> str:
    h = hashlib.sha256()
    for p in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def requested() -> bool:
    """Whether kernels may be compiled (``SWARM_JIT`` unset or not ``0``)."""
    return os.environ.get("SWARM_JIT", "1") != "0"


def numba_module() -> Any:
    """numba, set up for the laws (imported on first use), or None if it is not installed or not wanted."""
    if not _state["tried"]:
        _state["tried"] = True
        if requested():
            base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
            os.environ.setdefault("NUMBA_CACHE_DIR", str(base / "swarm-numba" / _source_hash()))
            os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")
            nb: Any = None
            try:
                import numba
                import numba.extending

                nb = numba
            except ImportError as exc:  # numba is a dependency: say why the laws run interpreted
                warnings.warn(f"swarm.jit: numba is not importable ({exc}); kernels run interpreted", stacklevel=2)
            if nb is not None:
                _compile_sin_cos(nb)
                for fn, inline in _LAWS:
                    nb.extending.register_jitable(inline=inline)(fn)
            _state["numba"] = nb
    return _state["numba"]


def sin_cos(x: float) -> tuple[float, float]:
    """(sin x, cos x): the C library's sin and cos interpreted, its sincos (one call for both) compiled.

    glibc's sincos gives the numbers of its sin and cos (``tests/test_jit.py`` checks 4,500 arguments, tiny to
    huge).  The compiler fuses a sin and a cos of one argument by itself only when both land in one basic block.
    A C library without ``sincos`` gets the two calls compiled as well.
    """
    return math.sin(x), math.cos(x)


def _compile_sin_cos(nb: Any) -> None:
    # untyped modules, taken as Any
    ir: Any = importlib.import_module("llvmlite.ir")
    cgutils: Any = importlib.import_module("numba.core.cgutils")
    nbtypes: Any = importlib.import_module("numba.core.types")

    @nb.extending.intrinsic  # type: ignore[untyped-decorator]
    def _sincos(typingctx: Any, x: Any) -> Any:
        sig = nbtypes.UniTuple(nbtypes.float64, 2)(nbtypes.float64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            dbl = ir.DoubleType()
            fnty = ir.FunctionType(ir.VoidType(), [dbl, dbl.as_pointer(), dbl.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "sincos")
            s_out, c_out = cgutils.alloca_once(builder, dbl), cgutils.alloca_once(builder, dbl)
            builder.call(fn, [args[0], s_out, c_out])
            return context.make_tuple(builder, signature.return_type, [builder.load(s_out), builder.load(c_out)])

        return sig, codegen

    have_sincos = hasattr(ctypes.CDLL(None), "sincos")  # glibc's libm, which the interpreter has loaded

    @nb.extending.overload(sin_cos)  # type: ignore[untyped-decorator]
    def _sin_cos(x: Any) -> Any:
        def impl(x: Any) -> Any:  # numba wants the overload's very signature, annotations included
            return _sincos(x)

        def two_calls(x: Any) -> Any:
            return math.sin(x), math.cos(x)

        return impl if have_sincos else two_calls


def enabled() -> bool:
    """Whether kernels run compiled (numba installed and wanted); imports numba on the first call."""
    return numba_module() is not None


class Kernel(Generic[P, R]):
    """A loop over robots (and ticks) that calls laws: compiled on its first call if ``enabled()``.

    ``parallel``: a second, multi-threaded build of the same source whose ``prange`` loops run on every core
    (``kernel.parallel(...)``); interpreted, ``prange`` is ``range``.
    """

    def __init__(self, fn: Callable[P, R]) -> None:
        self.fn = fn
        self._serial: Callable[P, R] | None = None
        self._parallel: Callable[P, R] | None = None
        self.__doc__ = fn.__doc__
        self.__name__ = getattr(fn, "__name__", "kernel")

    def _build(self, parallel: bool) -> Callable[P, R]:
        nb = numba_module()
        if nb is None:
            return self.fn
        fn: Any = self.fn
        # The same code with numba's prange for this module's; the parallel build under its own name, as numba's
        # cache tells builds apart by the function's name, not by their options.
        py = types.FunctionType(fn.__code__, {**fn.__globals__, "prange": nb.prange}, fn.__name__, fn.__defaults__,
                                fn.__closure__)
        py.__qualname__ = fn.__qualname__ + ("_parallel" if parallel else "")
        py.__module__ = fn.__module__
        compiled: Callable[P, R] = nb.njit(cache=True, fastmath=False, error_model="numpy", parallel=parallel)(py)
        return compiled

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        if self._serial is None:
            self._serial = self._build(False)
        return self._serial(*args, **kwargs)

    def parallel(self, *args: P.args, **kwargs: P.kwargs) -> R:
        if self._parallel is None:
            self._parallel = self._build(True)
        return self._parallel(*args, **kwargs)


def kernel(fn: Callable[P, R]) -> Kernel[P, R]:
    """Mark ``fn`` as a kernel (see ``Kernel``)."""
    return Kernel(fn)


def prange(*args: int) -> range:
    """``range`` for the interpreter; numba's ``prange`` in a compiled kernel (numba knows this name)."""
    return range(*args)
