"""The laws written once (swarm.jit): numba's build of a kernel and the interpreter give the same numbers, bit for
bit, which is what lets an interpreted agent reproduce the compiled simulator exactly."""

from __future__ import annotations

import numpy as np
import pytest

from swarm import jit
from swarm.angles import _wrap_rows
from swarm.control import _law_rows, _phi_rows, _sinc_rows
from swarm.delay_buffer import _interpolate_rows
from swarm.observer import ObserverBank, _observe_rows
from swarm.scenario import load_scenario, with_generated_formation, with_overrides
from swarm.sim import _run_ticks, simulate
from swarm.tick import _input_rows
from swarm.unicycle import _arc_rows

pytestmark = pytest.mark.skipif(not jit.enabled(), reason="numba is not installed (or SWARM_JIT=0)")


def both(kernel: jit.Kernel, *args: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Run the compiled and the interpreted kernel on copies of the same arguments; return both sets after."""
    a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    b = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    kernel(*a)
    kernel.fn(*b)
    return a, b


def same(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)  # NaN == NaN here, and nothing else is allowed to differ
            assert x.tobytes() == y.tobytes()  # to the bit, signs of zero included


rng = np.random.default_rng(11)
M = 4000


def angles(m: int) -> np.ndarray:
    a = rng.uniform(-20.0, 20.0, m)
    a[:8] = [0.0, -0.0, np.pi, -np.pi, 2 * np.pi, 1e-300, np.nan, 7 * np.pi]
    return a


@jit.kernel
def _sin_cos_rows(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1] = jit.sin_cos(x[i])


def test_sin_cos_is_one_sincos_call_with_the_numbers_of_sin_and_cos() -> None:
    x = np.concatenate((angles(M), rng.uniform(-1e-3, 1e-3, 500), [1e22, -1e300]))
    compiled, interpreted = both(_sin_cos_rows, x, np.empty((len(x), 2)))
    same(compiled, interpreted)
    np.testing.assert_array_equal(interpreted[1], np.column_stack((np.sin(x), np.cos(x))))
    # A build of its own: one loaded from numba's cache (a second run) has no LLVM to inspect.
    fresh = jit.numba_module().njit(cache=False)(_sin_cos_rows.fn)  # type: ignore[union-attr]
    fresh(x, np.empty((len(x), 2)))
    assert "sincos" in "".join(fresh.inspect_llvm().values())


def test_wrap() -> None:
    same(*both(_wrap_rows, angles(M), np.empty(M)))


def test_phi_and_sinc() -> None:
    v = np.concatenate((rng.normal(size=M), [0.0, -0.0, 1e-300, -1e-300, np.nan]))
    alpha = rng.uniform(0.01, 1.0, len(v))
    alpha[:3] = [1.0, 0.5, 0.8]
    same(*both(_phi_rows, v, alpha, np.empty(len(v))))
    same(*both(_sinc_rows, angles(M), np.empty(M)))


def test_arc() -> None:
    q = np.column_stack((rng.normal(size=M), rng.normal(size=M), angles(M)))
    u = np.column_stack((rng.normal(size=M), rng.normal(size=M) * 3))
    u[:50, 1] = rng.uniform(-1e-5, 1e-5, 50)  # the Taylor branch
    h = rng.uniform(1e-4, 1.0, M)
    same(*both(_arc_rows, q, u, h, True, np.empty((M, 3))))


def test_law_and_input() -> None:
    xi = np.column_stack((rng.normal(size=M), rng.normal(size=M), angles(M)))
    nu, om = rng.normal(size=M), rng.normal(size=M)
    k = rng.uniform(0.1, 5.0, (M, 3))
    kappa, alpha = rng.uniform(0.1, 20.0, M), rng.uniform(0.05, 1.0, M)
    same(*both(_law_rows, xi, nu, om, k, kappa, alpha, np.empty((M, 2))))
    q = np.column_stack((rng.normal(size=M), rng.normal(size=M), angles(M)))
    vmax, ommax = np.where(rng.random(M) < 0.5, np.inf, 0.5), np.where(rng.random(M) < 0.5, np.inf, 0.7)
    same(*both(_input_rows, q, np.empty((M, 2)), False, xi, nu, om, k, kappa, alpha, vmax, ommax,
               np.empty((M, 2)), np.empty((M, 3))))


def test_interpolation() -> None:
    a, b = rng.normal(size=(M, 6)), rng.normal(size=(M, 6))
    a[:, 2], b[:, 2] = angles(M), angles(M)
    ta = rng.uniform(0, 10, M)
    tb = ta + 0.01
    tq = ta + rng.uniform(0, 0.01, M)
    same(*both(_interpolate_rows, tq, ta, a, tb, b, np.empty((M, 6))))


@pytest.mark.parametrize("kind", [0, 1])
def test_observer(kind: int) -> None:
    n = 50
    bank = ObserverBank.create(kind=np.full(n, kind), lam1=rng.uniform(1, 4, (n, 3)), lam2=rng.uniform(1, 4, (n, 3)),
                               initial_error=rng.normal(size=(n, 3)) * 0.2, h_max=np.full(n, 0.01))
    fields = ("kind", "lam1", "lam2", "initial_error", "h_max", "q_hat", "aux", "q_tilde", "t_last", "cs_last",
              "u_last")
    state_c = [getattr(bank, f).copy(order="K") for f in fields]
    state_i = [getattr(bank, f).copy(order="K") for f in fields]
    rows = np.arange(n)
    for step in range(30):
        t = np.full(n, 0.01 * step + rng.uniform(0, 0.02 if step % 7 == 0 else 0.0))
        q = np.column_stack((rng.normal(size=n), rng.normal(size=n), angles(n)))
        u = rng.normal(size=(n, 2))
        vc, vi = np.empty((n, 3)), np.empty((n, 3))
        _observe_rows(*state_c, rows, t, q, u, np.empty((n, 2)), False, vc)
        _observe_rows.fn(*state_i, rows, t, q, u, np.empty((n, 2)), False, vi)
        same([vc, *state_c], [vi, *state_i])


@pytest.mark.parametrize("n", [3, 40])
def test_simulator_compiled_equals_interpreted(n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole simulator kernel, compiled and (serial and parallel) and interpreted: the same record."""
    base = load_scenario("paper")
    sc = with_overrides(base if n == 3 else with_generated_formation(base, "chain", n), duration=3.5, dt=0.01)
    compiled = simulate(sc).values
    monkeypatch.setattr("swarm.sim.PARALLEL_FROM", 1)
    parallel = simulate(sc).values
    monkeypatch.setattr(_run_ticks, "_serial", _run_ticks.fn)
    monkeypatch.setattr(_run_ticks, "_parallel", _run_ticks.fn)
    interpreted = simulate(sc).values
    assert compiled.tobytes() == interpreted.tobytes()
    assert parallel.tobytes() == interpreted.tobytes()
