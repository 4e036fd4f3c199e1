"""One scheduler table: every task with its rate and time budget, run in data-flow order.

As ArduPilot's AP_Scheduler, a main loop runs at a fixed rate (400 Hz) and every other
task runs at an integer divisor of it. Rates are checked when the scheduler is built;
a rate that does not divide the main rate is an error, not a silent rounding. Each
task's cost is measured with the HAL's CPU-time counter (not the simulated clock,
which stands still during a lock-step tick) and an overrun of its budget is counted.
Slow tasks are spread over phases so that they do not all land on the same tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field


class SchedulerError(ValueError):
    """The scheduler table is inconsistent (a rate that does not divide the main rate, ...)."""


@dataclass(frozen=True, slots=True)
class Task:
    """One row of the scheduler table: name, callable, rate (Hz), time budget (µs).

    ``phase`` pins a slow task to a tick of its period (0 = the ticks where every task
    runs), so that slow tasks that feed each other run on the same tick in table order;
    ``None`` lets the scheduler spread it.
    """

    name: str
    fn: Callable[[], None]
    rate_hz: int
    budget_us: int
    phase: int | None = None


@dataclass(slots=True)
class TaskStats:
    """Run count, total and worst cost (ns) and overruns of one task."""

    runs: int = 0
    total_ns: int = 0
    max_ns: int = 0
    overruns: int = 0
    errors: int = 0
    last_error: str = ""

    @property
    def mean_us(self) -> float:
        return self.total_ns * 1e-3 / self.runs if self.runs else 0.0

    @property
    def max_us(self) -> float:
        return self.max_ns * 1e-3


@dataclass(slots=True)
class _Slot:
    task: Task
    divisor: int
    phase: int
    budget_ns: int = 0
    stats: TaskStats = field(default_factory=TaskStats)


class Scheduler:
    """Runs a table of tasks at integer divisors of ``main_rate_hz``.

    ``cpu_ns`` is a monotonic counter (integer ns, any origin) used only to measure
    task cost. A task that raises is counted and reported through ``on_error``; the
    loop itself never lets an exception escape (the vehicle must keep flying).
    """

    def __init__(
        self,
        main_rate_hz: int,
        tasks: list[Task],
        cpu_ns: Callable[[], int],
        on_error: Callable[[str, Exception], None] | None = None,
    ) -> None:
        if main_rate_hz <= 0:
            raise SchedulerError(f"main rate must be positive, got {main_rate_hz}")
        self.main_rate_hz = main_rate_hz
        self._cpu_ns = cpu_ns
        self._on_error = on_error
        self._slots: list[_Slot] = []
        names: set[str] = set()
        phase_load: dict[int, list[int]] = {}
        for task in tasks:
            if task.name in names:
                raise SchedulerError(f"task {task.name!r} appears twice in the table")
            names.add(task.name)
            if task.rate_hz <= 0 or task.rate_hz > main_rate_hz or main_rate_hz % task.rate_hz:
                raise SchedulerError(
                    f"task {task.name!r}: rate {task.rate_hz} Hz must divide the main rate {main_rate_hz} Hz"
                )
            if task.budget_us <= 0:
                raise SchedulerError(f"task {task.name!r}: budget must be positive")
            div = main_rate_hz // task.rate_hz
            # Put slow tasks on the least loaded phase of their period.
            load = phase_load.setdefault(div, [0] * div)
            if task.phase is not None:
                if not 0 <= task.phase < div:
                    raise SchedulerError(f"task {task.name!r}: phase {task.phase} outside 0..{div - 1}")
                phase = task.phase
            else:
                phase = min(range(div), key=lambda k: load[k]) if div > 1 else 0
            load[phase] += 1
            self._slots.append(_Slot(task, div, phase, task.budget_us * 1000))
        self.tick_count = 0
        self.loop_overruns = 0
        self._period_ns = 1_000_000_000 // main_rate_hz
        # The tasks due on each tick of the common period, in table order, precomputed so
        # that a tick does no modulo arithmetic per task.
        period = math.lcm(*(s.divisor for s in self._slots)) if self._slots else 1
        self._due = [[(k, s.task.fn) for k, s in enumerate(self._slots) if t % s.divisor == s.phase]
                     for t in range(period)]
        n = len(self._slots)
        self._runs = [0] * n
        self._total_ns = [0] * n
        self._max_ns = [0] * n
        self._overruns = [0] * n
        self._budget_ns = [s.budget_ns for s in self._slots]

    @property
    def tasks(self) -> list[Task]:
        return [s.task for s in self._slots]

    def stats(self) -> dict[str, TaskStats]:
        """Per-task statistics (a snapshot)."""
        out = {}
        for k, s in enumerate(self._slots):
            st = s.stats
            st.runs, st.total_ns, st.max_ns, st.overruns = (self._runs[k], self._total_ns[k], self._max_ns[k],
                                                            self._overruns[k])
            out[s.task.name] = st
        return out

    def reset_stats(self) -> None:
        """Start the cost statistics afresh (benchmarks measure a steady phase)."""
        n = len(self._slots)
        self._runs, self._total_ns, self._max_ns, self._overruns = [0] * n, [0] * n, [0] * n, [0] * n

    def tick(self) -> None:
        """Run the tasks due on this tick, in table order."""
        n = self.tick_count
        cpu = self._cpu_ns
        runs, total, worst, over, budget = self._runs, self._total_ns, self._max_ns, self._overruns, self._budget_ns
        t_loop = t0 = cpu()
        for k, fn in self._due[n % len(self._due)]:
            try:
                fn()
            except Exception as err:  # the loop must survive a faulty task
                self._fault(k, err)
            t1 = cpu()
            dt = t1 - t0
            t0 = t1
            runs[k] += 1
            total[k] += dt
            if dt > worst[k]:
                worst[k] = dt
            if dt > budget[k]:
                over[k] += 1
        if t0 - t_loop > self._period_ns:
            self.loop_overruns += 1
        self.tick_count = n + 1

    def _fault(self, k: int, err: Exception) -> None:
        slot = self._slots[k]
        slot.stats.errors += 1
        slot.stats.last_error = repr(err)
        if self._on_error is not None:
            self._on_error(slot.task.name, err)

    def table_text(self) -> str:
        """The table with measured costs, as a Markdown table."""
        self.stats()
        rows = ["| task | rate Hz | budget µs | runs | mean µs | max µs | overruns | errors |",
                "|---|---|---|---|---|---|---|---|"]
        for s in self._slots:
            st = s.stats
            rows.append(f"| {s.task.name} | {s.task.rate_hz} | {s.task.budget_us} | {st.runs} | "
                        f"{st.mean_us:.1f} | {st.max_us:.1f} | {st.overruns} | {st.errors} |")
        return "\n".join(rows)
