"""Scheduler table: rate validation, order, divisors, overruns, fault isolation."""

import pytest

from fcu.scheduler import Scheduler, SchedulerError, Task


class FakeCpu:
    """A CPU counter the test advances by hand (ns)."""

    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        return self.t


def test_rejects_rate_that_does_not_divide_main_rate():
    with pytest.raises(SchedulerError, match="must divide"):
        Scheduler(400, [Task("a", lambda: None, 150, 10)], FakeCpu())


@pytest.mark.parametrize("rate", [0, -5, 800])
def test_rejects_bad_rates(rate):
    with pytest.raises(SchedulerError):
        Scheduler(400, [Task("a", lambda: None, rate, 10)], FakeCpu())


def test_rejects_duplicate_names_and_bad_budget():
    with pytest.raises(SchedulerError, match="twice"):
        Scheduler(400, [Task("a", lambda: None, 400, 10), Task("a", lambda: None, 200, 10)], FakeCpu())
    with pytest.raises(SchedulerError, match="budget"):
        Scheduler(400, [Task("a", lambda: None, 400, 0)], FakeCpu())


def test_runs_each_task_at_its_rate_in_table_order():
    calls: list[str] = []
    tasks = [Task(n, (lambda n=n: calls.append(n)), r, 100) for n, r in
             [("fast", 400), ("half", 200), ("slow", 50), ("slow2", 50), ("hz1", 1)]]
    sch = Scheduler(400, tasks, FakeCpu())
    for _ in range(800):
        sch.tick()
    counts = {n: calls.count(n) for n in ("fast", "half", "slow", "slow2", "hz1")}
    assert counts == {"fast": 800, "half": 400, "slow": 100, "slow2": 100, "hz1": 2}
    # data-flow order within a tick
    first_tick = calls[: calls.index("fast", 1)]
    assert first_tick == sorted(first_tick, key=["fast", "half", "slow", "slow2", "hz1"].index)


def test_slow_tasks_are_spread_over_phases():
    ticks: dict[str, list[int]] = {"a": [], "b": []}
    sch = Scheduler(400, [], FakeCpu())
    sch = Scheduler(400, [Task("a", lambda: ticks["a"].append(sch.tick_count), 50, 10),
                          Task("b", lambda: ticks["b"].append(sch.tick_count), 50, 10)], FakeCpu())
    for _ in range(16):
        sch.tick()
    assert set(ticks["a"]).isdisjoint(ticks["b"])


def test_counts_overruns_against_budget():
    cpu = FakeCpu()

    def slow() -> None:
        cpu.t += 50_000

    def fast() -> None:
        cpu.t += 5_000

    sch = Scheduler(400, [Task("slow", slow, 400, 20), Task("fast", fast, 400, 20)], cpu)
    for _ in range(10):
        sch.tick()
    st = sch.stats()
    assert st["slow"].overruns == 10 and st["fast"].overruns == 0
    assert st["slow"].mean_us == pytest.approx(50.0)
    assert "slow" in sch.table_text()


def test_faulty_task_is_counted_and_the_loop_goes_on():
    seen: list[str] = []
    ran: list[int] = []

    def boom() -> None:
        raise RuntimeError("broken")

    sch = Scheduler(400, [Task("boom", boom, 400, 10), Task("after", lambda: ran.append(1), 400, 10)], FakeCpu(),
                    on_error=lambda name, err: seen.append(name))
    for _ in range(3):
        sch.tick()
    assert sch.stats()["boom"].errors == 3 and len(ran) == 3 and seen == ["boom"] * 3


def test_pinned_phase_keeps_chained_slow_tasks_on_one_tick():
    order: list[tuple[int, str]] = []
    sch = Scheduler(400, [], FakeCpu())
    sch = Scheduler(400, [Task("filler", lambda: None, 100, 10),
                          Task("a", lambda: order.append((sch.tick_count, "a")), 100, 10, phase=0),
                          Task("b", lambda: order.append((sch.tick_count, "b")), 100, 10, phase=0)], FakeCpu())
    for _ in range(8):
        sch.tick()
    assert order == [(0, "a"), (0, "b"), (4, "a"), (4, "b")]
    with pytest.raises(SchedulerError, match="phase"):
        Scheduler(400, [Task("x", lambda: None, 100, 10, phase=4)], FakeCpu())
