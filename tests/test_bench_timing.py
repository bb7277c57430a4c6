"""The bench's timing rule (``bench.timing.measure``) on fake clocks: which repeats it takes
and which time it reports, independent of how fast this machine is."""
from __future__ import annotations

import pytest

from softbody_app.bench.timing import MAX_REPEATS, MIN_TOTAL_SECONDS, measure


class FakeHost:
    """A process whose calls take given CPU seconds and, on a loaded host, more wall seconds:
    each call advances the CPU clock by its cost and the wall clock by cost + the wait."""

    def __init__(self, costs, waits=None):
        self.costs = list(costs)
        self.waits = list(waits) if waits is not None else [0.0] * len(self.costs)
        self.cpu = self.wall = 0.0
        self.calls = 0

    def cpu_clock(self):
        return self.cpu

    def wall_clock(self):
        return self.wall

    def run(self, stop_at=None):
        def once(*_):
            i = self.calls
            self.calls += 1
            self.cpu += self.costs[i]
            self.wall += self.costs[i] + self.waits[i]
            return i, stop_at is not None and i >= stop_at
        return once


def timed(host, **kw):
    return measure(host.run(kw.pop("stop_at", None)), cpu_clock=host.cpu_clock,
                   wall_clock=host.wall_clock, **kw)


def test_short_runs_repeat_to_the_limit_and_the_minimum_is_reported():
    # 0.1 s runs: five repeats add up to 0.5 s < 1 s, so the repeat limit ends them; a load
    # spike in one run (the 0.4 s one) cannot raise the result
    host = FakeHost([0.12, 0.4, 0.1, 0.11, 0.13, 0.1, 0.1])
    t = timed(host)
    assert t["repeats"] == MAX_REPEATS == 5 and host.calls == 5
    assert t["cpu"] == pytest.approx(0.1)
    assert t["first"] == 0


def test_repeats_stop_once_their_cpu_time_adds_up_to_a_second():
    host = FakeHost([0.4, 0.35, 0.3, 0.2, 0.2])
    t = timed(host)
    # 0.4 + 0.35 = 0.75 < 1; + 0.3 = 1.05 >= 1: three runs
    assert MIN_TOTAL_SECONDS == 1.0
    assert t["repeats"] == 3 and t["cpu"] == pytest.approx(0.3)


def test_a_long_run_is_timed_once():
    host = FakeHost([2.5, 0.1])
    assert timed(host)["repeats"] == 1


def test_wall_and_cpu_are_each_the_minimum_of_their_own_clock():
    # a loaded host: the process waits for a core, which wall time counts and CPU time does not
    host = FakeHost([0.3, 0.2, 0.25, 0.5], waits=[0.0, 0.9, 0.05, 0.0])
    t = timed(host)
    assert t["repeats"] == 4
    assert t["cpu"] == pytest.approx(0.2)
    assert t["wall"] == pytest.approx(0.3)  # the 0.2 s run waited 0.9 s: its wall is 1.1 s


def test_cpu_time_ignores_a_wait_that_wall_time_counts():
    quiet = timed(FakeHost([0.2] * 5))
    loaded = timed(FakeHost([0.2] * 5, waits=[0.3] * 5))
    assert loaded["cpu"] == pytest.approx(quiet["cpu"])
    assert loaded["wall"] == pytest.approx(quiet["wall"] + 0.3)


def test_a_run_that_asks_to_stop_is_not_repeated():
    host = FakeHost([0.01] * 5)
    t = timed(host, stop_at=0)  # a divergence: repeating only reproduces it
    assert t["repeats"] == 1 and host.calls == 1


def test_the_configured_repeats_bound_the_count():
    host = FakeHost([0.01] * 5)
    assert timed(host, max_repeats=1)["repeats"] == 1
    assert timed(FakeHost([0.01] * 5), max_repeats=3)["repeats"] == 3


def test_preparation_is_not_timed():
    host = FakeHost([0.1] * 5)
    built = []

    def prepare():
        host.cpu += 5.0  # building a model or a simulation: costly, but not the run
        host.wall += 5.0
        built.append(len(built))
        return built[-1]

    seen = []

    def once(argument):
        seen.append(argument)
        return host.run()(argument)

    t = measure(once, prepare, cpu_clock=host.cpu_clock, wall_clock=host.wall_clock)
    assert t["cpu"] == pytest.approx(0.1) and t["wall"] == pytest.approx(0.1)
    assert seen == built == [0, 1, 2, 3, 4]  # each run gets a fresh prepared argument


def test_a_solve_ivp_run_is_abandoned_on_cpu_time_not_wall_time(monkeypatch):
    # the budget reads the CPU clock, every BUDGET_CHECK_EVERY evaluations: a host whose load
    # stretches wall time does not abandon a run, one that spends the CPU does
    import numpy as np

    from softbody_app.bench import ode_system
    from softbody_app.core import build_model, load_preset

    model = build_model(load_preset("free").with_values({"body.n": 2}))
    clock = {"cpu": 0.0}
    monkeypatch.setattr(ode_system.time, "process_time", lambda: clock["cpu"])
    monkeypatch.setattr(ode_system.time, "perf_counter", lambda: 1e9)  # wall: far over any budget
    system = ode_system.FlatSystem(model, budget_seconds=1.0)
    system.start_clock()
    y = system.initial_y()
    for _ in range(3 * ode_system.BUDGET_CHECK_EVERY):
        assert np.isfinite(system.rhs(0.0, y)).all()
    clock["cpu"] = 1.5  # the run has now spent 1.5 s of CPU
    with pytest.raises(ode_system.BudgetExceeded):
        for _ in range(ode_system.BUDGET_CHECK_EVERY):
            system.rhs(0.0, y)
