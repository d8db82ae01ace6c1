"""bench/compiled.py: the C transcription the compiled-kernel decision is measured with.

Its rows are only worth anything if it computes what the service computes. These tests build
it with this machine's compiler (skipped where there is none) and check, without timing
anything: the same bits as the Python on normal and saturating states, a wrong constant caught,
the refusal off its path, and rows that say why where nothing can be built.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench import bench_tick, compiled
from hexa_offboard.config import load_deployment
from hexa_offboard.offboard import OffboardService


@pytest.fixture(scope="module")
def service():
    s = OffboardService(load_deployment(bench_tick.SITL_YAML), log_dir=None, out=lambda line: None)
    s.mission.start(0.0, np.eye(4))
    return s


@pytest.fixture(scope="module")
def module(tmp_path_factory):
    try:
        return compiled.build(str(tmp_path_factory.mktemp("compiled")))
    except compiled.Unavailable as e:
        pytest.skip(f"compiled reference not buildable here: {e}")


def _flat(service, n, scale, seed):
    """(x, r) pairs about the mission's reference: errors of `scale` (0.02 flies; 2.0 saturates
    some: rates and velocity errors a hundred times larger)."""
    out = []
    for now, st in bench_tick._cases(service, n, seed=seed):
        x = (*st.R.ravel().tolist(), *st.p.tolist(), *(scale / 0.02 * st.omega).tolist(), *(scale / 0.02 * st.v).tolist())
        out.append((tuple(x), service.mission.reference_flat(now)))
    return out


def test_same_bits_as_the_python_on_flying_and_saturating_states(service, module):
    compiled.configure(module, service.controller, service.step.allocator)
    flying = compiled.check_identical(module, service.controller, service.step.allocator, _flat(service, 300, 0.02, 1))
    hard = _flat(service, 300, 2.0, 2)
    compiled.check_identical(module, service.controller, service.step.allocator, hard)
    assert flying > 250  # the exact path was compared, not only the "outside the box" answer
    outside = sum(service.step.allocator._exact_fn(*service.controller.evaluate_flat(x, r)[0]) is None for x, r in hard)
    assert outside > 0  # and so was the box check's refusal


def test_same_bits_on_the_reference_itself(service, module):
    """States exactly on the reference at rest (before take-off moves it): the errors are
    exact zeros, where only the order of a subtraction decides the sign of zero."""
    compiled.configure(module, service.controller, service.step.allocator)
    flat = []
    for now in (0.0, 0.5, 1.0, 2.0):
        r = service.mission.reference_flat(now)
        flat.append(((*r[:12], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), r))
        flat.append(((*r[:12], *r[12:18]), r))  # moving with it: body twist equal to the reference's
    compiled.check_identical(module, service.controller, service.step.allocator, flat)


def test_a_failed_rotor_keeps_the_same_bits(service, module):
    """The exact path with a rotor out: an octorotor (rank 6 with seven rotors) with rotor 2
    failed, so the C must write each thrust to its rotor's slot and leave the failed one 0."""
    from bench.bench_allocation import _octorotor
    from hexa_offboard.allocation import Allocator

    octo = Allocator.from_airframe(_octorotor())
    octo.set_rotor_failed(2)
    compiled.configure(module, service.controller, octo)
    try:
        exact = compiled.check_identical(module, service.controller, octo, _flat(service, 300, 0.02, 6))
    finally:
        compiled.configure(module, service.controller, service.step.allocator)
    assert exact > 0


def test_a_wrong_constant_is_caught(service, module):
    c, al = service.controller, service.step.allocator
    module.setup((float(c.mass), float(c._kp2) * (1 + 1e-15), *c._Hd, *c._Jd, *c._Kd_diag, float(c._g[2]), float(c._half_trK)),
                 al._P.tolist(), [int(i) for i in al._act], al._lo.tolist(), al._hi.tolist(), int(al.n_rotors))  # fmt: skip
    try:
        with pytest.raises(AssertionError, match="controller"):
            compiled.check_identical(module, c, al, _flat(service, 50, 0.02, 3))
    finally:
        compiled.configure(module, c, al)


def test_the_sign_of_zero_counts():
    """== takes -0.0 for 0.0; the check does not."""
    assert compiled.bits(((0.0, 1.0), 2.0)) != compiled.bits(((-0.0, 1.0), 2.0))
    assert compiled.bits(None) is None and compiled.bits([1.5]) == compiled.bits((1.5,))


def test_bad_arguments_are_refused(service, module):
    compiled.configure(module, service.controller, service.step.allocator)
    x, r = _flat(service, 1, 0.02, 4)[0]
    with pytest.raises(TypeError):
        module.evaluate_flat(x[:17], r)
    with pytest.raises(TypeError):
        module.evaluate_flat(x, list(r))
    with pytest.raises(TypeError):
        module.exact(1.0, 2.0)
    assert module.exact(*([float("nan")] * 6)) is None  # NaN fails the box check, as in Python


@pytest.mark.parametrize("flag", ["_Jdiag", "_Kdiag", "_Kd_is_diag", "_g_is_vertical"])
def test_off_its_path_it_refuses(service, module, monkeypatch, flag):
    monkeypatch.setattr(service.controller, flag, False)
    with pytest.raises(compiled.Unavailable, match="diagonal"):
        compiled.configure(module, service.controller, service.step.allocator)


def test_the_rows_time_both_pairs(service, module):
    """The success path: both rows have a median and the Python pair's as their baseline (no
    figure is judged: these rows have no target)."""
    spare = OffboardService(load_deployment(bench_tick.SITL_YAML), log_dir=None, out=lambda line: None)
    pair = lambda x, r, R: service.step.allocate(x, service.controller.evaluate_flat(x, r)[0])  # noqa: E731
    rows = compiled.rows(pair, spare, [(x, r, None) for x, r in _flat(service, 20, 0.02, 7)], reps=1, n_sleep=2, period=0.0)
    for row in rows.values():
        assert row["median"] > 0 and row["baseline_median"] > 0 and "target" not in row
    assert "bit-identical to the Python on 20 states" in rows["controller+allocation_compiled"]["note"]
    assert spare.step.allocator._exact_fn is not service.step.allocator._exact_fn  # only the spare was changed


def test_without_a_compiler_the_rows_say_why(service, monkeypatch):
    real = compiled.sysconfig.get_config_var
    monkeypatch.setattr(compiled.sysconfig, "get_config_var", lambda k: "/nonexistent/cc" if k == "CC" else real(k))
    rows = compiled.rows(lambda x, r, R: None, service, [(x, r, None) for x, r in _flat(service, 2, 0.02, 8)], reps=1, n_sleep=1)
    assert set(rows) == {"controller+allocation_compiled", "controller+allocation_compiled_after_sleep"}
    for row in rows.values():  # no compiler, or (on a machine without them) no Python headers
        assert row["median"] is None and row["note"].startswith("not measured: no ")


def test_a_reference_that_no_longer_matches_is_not_timed(service, monkeypatch):
    """If the controller changes and the C is not updated, the rows say so instead of timing it."""
    evaluate = service.controller.evaluate_flat

    def changed(x, r):
        w, *rest = evaluate(x, r)
        return ((w[0] * 2.0, *w[1:]), *rest)

    pair = lambda x, r, R: service.step.allocate(x, changed(x, r)[0])  # noqa: E731
    spare = OffboardService(load_deployment(bench_tick.SITL_YAML), log_dir=None, out=lambda line: None)
    monkeypatch.setattr(spare.controller, "evaluate_flat", changed)
    rows = compiled.rows(pair, spare, [(x, r, None) for x, r in _flat(service, 20, 0.02, 5)], reps=1, n_sleep=1)
    if rows["controller+allocation_compiled"]["note"].startswith("not measured: no"):
        pytest.skip(rows["controller+allocation_compiled"]["note"])
    for row in rows.values():
        assert row["median"] is None and "no longer matches" in row["note"]
