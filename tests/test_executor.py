"""The fixed-step loop on fake clocks: accounting, budget, overruns, guards and the safe state."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumo_cli.executor import Budget, Limits, RealTimeClock, VirtualClock, run_loop
from pneumo_cli.interfaces import Estimate, RawSample, Reference, ValveCommand
from pneumo_cli.recorder import Recorder, read_csv

PERIOD = 1e-3


class FakeTimer:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class FakeBackend:
    def __init__(self, timer=None, fail_read_at=None, fail_write_at=None):
        self.writes: list[tuple] = []
        self.safe_calls = 0
        self.reads = 0
        self.fail_read_at = fail_read_at
        self.fail_write_at = fail_write_at
        self.raw = RawSample(0.0, 0.0, 0.0, Estimate())

    def read(self):
        if self.reads == self.fail_read_at:
            raise OSError("DAQ unplugged")
        self.reads += 1
        return self.raw

    def write(self, command):
        if len(self.writes) == self.fail_write_at:
            raise OSError("write timeout")
        self.writes.append(command.as_tuple())

    def safe(self):
        self.safe_calls += 1


class Chain:
    def __init__(self, nan_at=None):
        self.estimate = Estimate(0.01, 0.0, 0.0, 3e5, 3e5)
        self.calls = 0
        self.nan_at = nan_at

    def update(self, raw):
        self.calls += 1
        if self.calls - 1 == self.nan_at:
            self.estimate.y = math.nan
        return self.estimate


class Traj:
    def at(self, t):
        return Reference(0.01)


class Ctrl:
    """Returns a fixed command; can burn fake time or raise at a given tick."""

    def __init__(self, command=(1.0, 0.0, 0.0, 1.0), timer=None, cost_s=0.0, raise_at=None, slow_ticks=()):
        self.command = ValveCommand(*command)
        self.timer = timer
        self.cost = cost_s
        self.raise_at = raise_at
        self.slow = set(slow_ticks)
        self.k = 0

    def reset(self):
        pass

    def step(self, t, ref, est):
        k = self.k
        self.k += 1
        if k == self.raise_at:
            raise ZeroDivisionError("gain / 0")
        if self.timer is not None and (not self.slow or k in self.slow):
            self.timer.now += self.cost
        return self.command


def loop(backend, chain, ctrl, n=100, budget=None, timer=None, clock=None, recorder=None, limits=None):
    recorder = recorder or Recorder()
    budget = budget or Budget(0.5 * PERIOD)
    return run_loop(backend, chain, ctrl, Traj(), recorder, PERIOD, n, budget, limits, clock or VirtualClock(), timer or FakeTimer())


def test_runs_every_tick_and_records_each():
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(), n=250)
    assert result.completed and result.ticks == 250
    assert len(backend.writes) == 250 and backend.safe_calls == 0  # a simulation's end needs no safe state
    log = result.recorder.as_arrays()
    assert log["t"][-1] == pytest.approx(0.249)
    assert log["u1"][0] == 1.0


def test_commands_are_clamped_to_the_valve_range():
    backend = FakeBackend()
    loop(backend, Chain(), Ctrl(command=(7.0, -2.0, 5.0, math.pi)), n=3)
    assert backend.writes[0] == (5.0, 0.0, 5.0, math.pi)


def test_overruns_are_counted_and_warn_policy_keeps_going():
    timer = FakeTimer()
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(timer=timer, cost_s=0.8e-3, slow_ticks=range(10, 20)), n=100, timer=timer,
                  budget=Budget(0.5e-3, "warn", 3))
    assert result.completed and result.overruns == 10 and result.worst_overrun_streak == 10
    assert len(backend.writes) == 100


def test_overrun_warnings_are_throttled():
    """Under the warn policy each overrun is counted but a warning goes out at most once a second."""
    timer = FakeTimer()
    warnings = []
    result = run_loop(FakeBackend(), Chain(), Ctrl(timer=timer, cost_s=0.8e-3), Traj(), Recorder(), PERIOD, 3000,
                      Budget(0.5e-3, "warn", 3), None, PacedClock(), timer, on_warning=warnings.append)
    assert result.completed and result.overruns == 3000
    # 3000 ticks of 0.8 ms fake compute = 2.4 s of wall time: warnings at 0, ~1 and ~2 s.
    assert len(warnings) == 3
    assert warnings[0].startswith("overrun at t = 0.000 s: compute 800 us over the 500 us budget (1 so far)")


def test_a_virtual_clock_counts_overruns_without_warning():
    """A simulation's overruns say the compute would not fit the tick: counted for the summary,
    never warned about per event (the virtual clock has no tick to miss)."""
    timer = FakeTimer()
    warnings = []
    result = run_loop(FakeBackend(), Chain(), Ctrl(timer=timer, cost_s=0.8e-3), Traj(), Recorder(), PERIOD, 3000,
                      Budget(0.5e-3, "warn", 3), None, VirtualClock(), timer, on_warning=warnings.append)
    assert result.completed and result.overruns == 3000
    assert warnings == []


class PacedClock:
    """A paced clock whose ticks are always on time (the loop's real-time policies apply)."""

    realtime = True

    def start(self):
        pass

    def wait(self, k, period):
        return 0.0


def test_abort_policy_stops_after_n_consecutive_overruns_in_the_safe_state():
    timer = FakeTimer()
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(timer=timer, cost_s=0.8e-3, slow_ticks=range(30, 100)), n=100, timer=timer,
                  budget=Budget(0.5e-3, "abort", 5), clock=PacedClock())
    assert result.stop_reason.startswith("5 consecutive overruns")
    assert result.realtime_limit == result.stop_reason
    assert backend.safe_calls == 1
    assert result.ticks == 35 and result.recorder.count == 35
    assert len(backend.writes) == 35  # the fifth overrun's command was written, then the safe state


def test_nan_estimate_drives_the_safe_state_within_the_tick():
    backend = FakeBackend()
    result = loop(backend, Chain(nan_at=40), Ctrl(), n=100)
    assert result.stop_reason == "non-finite sensor estimate"
    assert backend.safe_calls == 1 and len(backend.writes) == 40  # nothing written after the fault
    log = result.recorder.as_arrays()
    assert len(log["t"]) == 41 and math.isnan(log["y"][-1]) and math.isnan(log["u1"][-1])


def test_non_finite_command_is_refused():
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(command=(math.nan, 0, 0, 0)), n=10)
    assert result.stop_reason == "controller gave a non-finite valve command"
    assert backend.writes == [] and backend.safe_calls == 1


def test_controller_exception_drives_the_safe_state():
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(raise_at=12), n=100)
    assert result.stop_reason == "controller raised ZeroDivisionError: gain / 0"
    assert backend.safe_calls == 1 and len(backend.writes) == 12 and result.recorder.count == 13


@pytest.mark.parametrize("where", ["read", "write"])
def test_backend_failure_drives_the_safe_state(where):
    backend = FakeBackend(fail_read_at=20 if where == "read" else None, fail_write_at=20 if where == "write" else None)
    result = loop(backend, Chain(), Ctrl(), n=100)
    assert result.stop_reason.startswith(f"backend {where} failed: OSError")
    assert backend.safe_calls == 1 and len(backend.writes) == 20


def test_stroke_and_pressure_limits():
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(), n=10, limits=Limits(y_min=0.0, y_max=0.005))
    assert "outside the stroke limits" in result.stop_reason and backend.safe_calls == 1
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(), n=10, limits=Limits(pressure_max=2e5))
    assert "pressure above the limit" in result.stop_reason


def test_ctrl_c_drives_the_safe_state_and_keeps_every_tick(tmp_path):
    class Interrupting(Ctrl):
        def step(self, t, ref, est):
            if self.k == 57:
                raise KeyboardInterrupt
            return super().step(t, ref, est)

    backend = FakeBackend()
    recorder = Recorder(tmp_path / "log.csv", flush_every=100)
    result = loop(backend, Chain(), Interrupting(), n=1000, recorder=recorder)
    assert result.interrupted == "SIGINT" and result.stop_reason == "interrupted (Ctrl-C)"
    assert backend.safe_calls == 1
    recorder.close()
    assert len(read_csv(tmp_path / "log.csv")["t"]) == 57


class FakeWall:
    """A wall clock for RealTimeClock: sleeping and spinning advance it; ticks may be made late."""

    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def timer(self):
        self.now += 1e-7  # every read of the clock costs a little
        return self.now

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.now += seconds


def test_realtime_clock_paces_on_the_schedule_and_counts_missed_ticks():
    wall = FakeWall()
    clock = RealTimeClock(timer=wall.timer, sleep=wall.sleep)

    class Stall(Ctrl):
        def step(self, t, ref, est):
            if self.k == 10:
                wall.now += 3.5 * PERIOD  # one tick stalls for 3.5 periods
            return super().step(t, ref, est)

    backend = FakeBackend()
    skipped = []
    backend.skip = skipped.append
    from pneumo_cli.executor import MissedTicks

    result = run_loop(backend, Chain(), Stall(), Traj(), Recorder(), PERIOD, 100, Budget(0.5 * PERIOD), None, clock, wall.timer,
                      missed_policy=MissedTicks("warn"))  # the default aborts on a rate it can no longer meet
    assert result.missed_ticks == 3 and skipped == [3]  # the backend was told, so a simulator can catch up
    assert result.ticks == 97  # the loop skipped ahead rather than drift
    log = result.recorder.as_arrays()
    assert log["t"][11] == pytest.approx(14 * PERIOD)  # back on the original schedule
    assert wall.now - 100.0 == pytest.approx(100 * PERIOD, abs=2 * PERIOD)  # no accumulated drift
    assert max(log["late_us"][12:]) < 1.0


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 400), slow=st.sets(st.integers(0, 399), max_size=60))
def test_accounting_property(n, slow):
    """ticks + missed == n, overruns == number of slow ticks actually run, writes == ticks."""
    timer = FakeTimer()
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(timer=timer, cost_s=0.9e-3, slow_ticks=slow) if slow else Ctrl(), n=n, timer=timer,
                  budget=Budget(0.5e-3, "warn", 3))
    assert result.ticks == n and result.missed_ticks == 0
    assert result.overruns == len([k for k in slow if k < n])
    assert len(backend.writes) == n == result.recorder.count


def test_virtual_clock_reports_the_budget_but_never_acts_on_it():
    """A simulation's log must not depend on how loaded the machine was: the same overruns that
    abort a paced run leave a virtual-clock run complete, with the overruns counted."""
    timer = FakeTimer()
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(timer=timer, cost_s=0.8e-3, slow_ticks=range(30, 100)), n=100, timer=timer,
                  budget=Budget(0.5e-3, "abort", 5))
    assert result.completed and result.ticks == 100 and result.overruns == 70
    assert result.realtime_limit is None and result.safe_at_tick is None


# -- always-on sensor plausibility ------------------------------------------------------------

PLAUSIBLE = dict(plausible_y=(-1e-3, 0.0264), plausible_p=(-1e5, 0.79e6))


@pytest.mark.parametrize("field,value,says", [
    ("y", -7e-3, "position -7.000 mm is outside the physical stroke"),
    ("y", 0.030, "position 30.000 mm is outside the physical stroke"),
    ("pa", -2e5, "chamber pressure -200000 Pa is outside the plausible"),
    ("pb", 1.2e6, "chamber pressure 1200000 Pa is outside the plausible"),
])
def test_an_implausible_estimate_is_a_sensor_fault_with_no_stroke_margin(field, value, says):
    """The stroke margin and pressure limit are optional; these bounds are not."""
    chain = Chain()
    setattr(chain.estimate, field, value)
    backend = FakeBackend()
    result = loop(backend, chain, Ctrl(), n=10, limits=Limits(**PLAUSIBLE))
    assert result.stop_reason.startswith("sensor fault: ") and says in result.stop_reason
    assert result.ticks == 1 and backend.writes == [] and backend.safe_calls == 1


def test_plausible_estimates_at_the_stroke_ends_run_on():
    chain = Chain()
    chain.estimate.y = -0.5e-3  # an end stop seen through sensor noise
    result = loop(FakeBackend(), chain, Ctrl(), n=50, limits=Limits(**PLAUSIBLE))
    assert result.completed


def test_an_input_pinned_at_the_adc_rail_for_several_ticks_is_a_sensor_fault():
    backend = FakeBackend()
    backend.raw.pb_V = 10.0
    result = loop(backend, Chain(), Ctrl(), n=50, limits=Limits(rail_V=9.9999, rail_ticks=5))
    assert result.stop_reason == "sensor fault: an input pinned at the ADC rail (±9.9999 V) for 5 ticks"
    assert result.ticks == 5 and len(backend.writes) == 4 and backend.safe_calls == 1


def test_a_single_sample_at_the_rail_is_not_a_fault():
    class Blip(FakeBackend):
        def read(self):
            raw = super().read()
            raw.y_V = -10.0 if self.reads % 4 == 0 else 1.0
            return raw

    result = loop(Blip(), Chain(), Ctrl(), n=50, limits=Limits(rail_V=9.9999, rail_ticks=2))
    assert result.completed


# -- missed ticks, the backend's clock, flushing by wall time ------------------------------------


def test_missed_ticks_policy_abort_stops_once_the_rate_can_no_longer_be_met():
    from pneumo_cli.executor import MissedTicks

    wall = FakeWall()
    clock = RealTimeClock(timer=wall.timer, sleep=wall.sleep)

    class Stall(Ctrl):
        def step(self, t, ref, est):
            if self.k in (10, 20):
                wall.now += 3.5 * PERIOD
            return super().step(t, ref, est)

    backend = FakeBackend()
    result = run_loop(backend, Chain(), Stall(), Traj(), Recorder(), PERIOD, 100, Budget(0.5 * PERIOD), None, clock,
                      wall.timer, missed_policy=MissedTicks("abort", max_rate=0.05, max_consecutive=10))
    assert result.missed_ticks == 6 and result.stop_reason == "missed 6 of 100 ticks (6.00 %, limit 5 %)"
    assert result.realtime_limit == result.stop_reason and backend.safe_calls == 1


def test_missed_ticks_under_warn_finish_but_flag_the_limit_and_warn_throttled():
    from pneumo_cli.executor import MissedTicks

    wall = FakeWall()
    clock = RealTimeClock(timer=wall.timer, sleep=wall.sleep)

    class Stall(Ctrl):
        def step(self, t, ref, est):
            if self.k % 10 == 5:
                wall.now += 2.5 * PERIOD
            return super().step(t, ref, est)

    warned = []
    result = run_loop(FakeBackend(), Chain(), Stall(), Traj(), Recorder(), PERIOD, 200, Budget(0.5 * PERIOD), None,
                      clock, wall.timer, on_warning=warned.append, missed_policy=MissedTicks("warn", 0.01, 50))
    assert result.completed and result.missed_ticks > 2
    assert result.realtime_limit.startswith(f"missed {result.missed_ticks} of 200 ticks")
    assert result.worst_late_s >= 1.5 * PERIOD  # a 2.5-period tick makes the next one 1.5 periods late
    missed_warnings = [w for w in warned if w.startswith("missed ticks at t = ")]
    assert len(missed_warnings) == 1  # once a second of (fake) wall time, not once per miss


def test_backend_clock_counts_missed_edges_and_runs_the_edge_it_found():
    from pneumo_cli.executor import BackendClock

    class Board(FakeBackend):
        def __init__(self):
            super().__init__()
            self.waits = 0

        def wait_for_sample_clock(self):
            self.waits += 1
            return 2 if self.waits == 11 else 0  # the 11th wait finds two edges gone by

    board = Board()
    from pneumo_cli.executor import MissedTicks

    result = run_loop(board, Chain(), Ctrl(), Traj(), Recorder(), PERIOD, 50, Budget(0.5 * PERIOD), None,
                      BackendClock(board), FakeTimer(), missed_policy=MissedTicks("warn"))
    assert result.missed_ticks == 2 and result.ticks == 48
    assert board.waits == 48  # the edge that ended the late wait was used, not waited for again
    t = result.recorder.as_arrays()["t"]
    assert t[10] == pytest.approx(12 * PERIOD) and t[-1] == pytest.approx(49 * PERIOD)


def test_a_failing_sample_clock_wait_is_a_safe_stop():
    from pneumo_cli.executor import BackendClock

    class Board(FakeBackend):
        def wait_for_sample_clock(self):
            if self.reads == 7:
                raise OSError("DAQmx status -200474")
            return 0

    board = Board()
    from pneumo_cli.executor import MissedTicks

    result = run_loop(board, Chain(), Ctrl(), Traj(), Recorder(), PERIOD, 50, Budget(0.5 * PERIOD), None,
                      BackendClock(board), FakeTimer(), missed_policy=MissedTicks("warn"))
    assert result.stop_reason == "sample clock wait failed: OSError: DAQmx status -200474"
    assert result.ticks == 7 and board.safe_calls == 1


def test_the_log_is_flushed_by_wall_time_not_by_ticks_executed(tmp_path):
    """Under load a tick can take many periods: the flush follows the wall clock, so a kill -9
    loses at most ``flush_every_s`` of log however few ticks ran in it."""
    timer = FakeTimer()
    recorder = Recorder(tmp_path / "log.csv", flush_every=10**9)  # never by count
    flushed_at = []
    flush = recorder.flush
    recorder.flush = lambda: (flushed_at.append(recorder.count), flush())
    run_loop(FakeBackend(), Chain(), Ctrl(timer=timer, cost_s=0.03), Traj(), recorder, PERIOD, 20,
             Budget(0.5 * PERIOD), None, VirtualClock(), timer, flush_every_s=0.1)
    assert flushed_at[:-1] == [4, 8, 12, 16, 20]  # every 0.1 s of (fake) wall time: each 4th 30 ms tick
    recorder.close()


def test_a_paced_run_ends_in_the_safe_state_after_a_normal_end_too():
    backend = FakeBackend()
    result = loop(backend, Chain(), Ctrl(), n=20, clock=PacedClock())
    assert result.completed and result.safe_at_tick is None and backend.safe_calls == 1
