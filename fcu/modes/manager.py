"""The mode manager: the mode objects of this build, the current one, and changes through the table."""

from __future__ import annotations

from collections.abc import Iterable

from fcu.modes.base import MODE_TABLE, Mode, ModeChange, ModeConditions, ModeContext, ModeOutput, next_mode


class ModeManager:
    """Holds one object per mode; changes mode only as :func:`~fcu.modes.base.next_mode` allows."""

    def __init__(self, modes: Iterable[Mode], initial: int) -> None:
        self.modes: dict[int, Mode] = {}
        for m in modes:
            if m.number not in MODE_TABLE:
                raise ValueError(f"mode {m.name} ({m.number}) is not in the mode table")
            if MODE_TABLE[m.number].requires_position != m.requires_position:
                raise ValueError(f"mode {m.name}: requires_position disagrees with the mode table")
            self.modes[m.number] = m
        self.current: Mode = self.modes[initial]
        self.changes = 0

    @property
    def number(self) -> int:
        return self.current.number

    def request(self, number: int, cond: ModeConditions, ctx: ModeContext) -> ModeChange:
        """Ask for a mode; on success the old mode exits and the new one enters with ``ctx``."""
        if number not in self.modes:
            return ModeChange.UNKNOWN_MODE
        target, outcome = next_mode(self.current.number, number, cond)
        if outcome == ModeChange.CHANGED:
            self._switch(self.modes[target], ctx)
        return outcome

    def force(self, number: int, ctx: ModeContext) -> None:
        """Enter a mode without the table's checks (a failsafe's LAND; the mode's own logic copes)."""
        mode = self.modes[number]
        if mode is not self.current:
            self._switch(mode, ctx)
        else:
            mode.enter(ctx)

    def _switch(self, mode: Mode, ctx: ModeContext) -> None:
        self.current.exit(ctx)
        self.current = mode
        mode.enter(ctx)
        self.changes += 1

    def update(self, ctx: ModeContext) -> ModeOutput:
        return self.current.update(ctx)

    def wants_flight(self, ctx: ModeContext) -> bool:
        fn = getattr(self.current, "wants_flight", None)
        return ctx.flying if fn is None else bool(fn(ctx))

    @property
    def is_landing(self) -> bool:
        return bool(getattr(self.current, "is_landing", False))
