"""Shared crane rails: cranes on one rail set can never meet or pass (paper section 4.1).

Cranes on one rail set keep their order along x for ever. Each crane has a *reach*: the part
of the rails it can use while every other crane on them is pushed to the far ends with the
minimum separation between neighbours. A crane that starts a program (a job, parking, getting
out of the way) first *reserves* the span of x its whole path covers, including where it stands:

- a busy neighbour's reserved span must stay clear of it by the separation times the number of
  cranes in between (plus one), or the program waits;
- an idle neighbour standing in the way is asked to *yield*: it drives away to the nearest
  clear position, while the requesting crane waits where it is until the yield is done.

Busy spans never overlap and idle cranes never move, so separation holds at every instant;
``check_separation`` verifies it per step anyway and raises ``RailConflict`` if it ever fails.
"""

from __future__ import annotations

from dataclasses import dataclass, field

Span = tuple[float, float]


class RailConflict(RuntimeError):
    """Two cranes on one rail set came closer than the separation: a twin bug, never a state."""


@dataclass(frozen=True, slots=True)
class Clearance:
    """The answer to a reservation: granted or not, and who must yield to where."""

    granted: bool
    yields: tuple[tuple[str, float], ...] = ()


@dataclass
class RailSet:
    """One rail set: crane ids in order of x, their reach, their reservations."""

    order: tuple[str, ...]
    low_mm: float
    high_mm: float
    separation_mm: float
    reserved: dict[str, Span] = field(default_factory=dict)

    def __post_init__(self) -> None:
        needed = (len(self.order) - 1) * self.separation_mm
        if self.high_mm - self.low_mm < needed:
            raise ValueError("the rails are too short for the cranes and their separation")

    def index(self, crane: str) -> int:
        return self.order.index(crane)

    def reach(self, crane: str) -> Span:
        """The x range the crane can use (others pushed to the ends)."""
        i, n = self.index(crane), len(self.order)
        return (
            self.low_mm + i * self.separation_mm,
            self.high_mm - (n - 1 - i) * self.separation_mm,
        )

    def can_reach(self, crane: str, x_mm: float) -> bool:
        low, high = self.reach(crane)
        return low - 1e-6 <= x_mm <= high + 1e-6

    def _gap(self, a: str, b: str) -> float:
        return abs(self.index(a) - self.index(b)) * self.separation_mm

    def request(self, crane: str, span: Span, positions: dict[str, float]) -> Clearance:
        """May ``crane`` reserve ``span``? Idle neighbours in the way are listed to yield."""
        low, high = span
        yields: list[tuple[str, float]] = []
        for other in self.order:
            if other == crane:
                continue
            left = self.index(other) < self.index(crane)
            gap = self._gap(crane, other)
            busy = self.reserved.get(other)
            if busy is not None:
                clear = busy[1] + gap <= low if left else high + gap <= busy[0]
                if not clear:
                    return Clearance(False)
                continue
            x = positions[other]
            if left and x > low - gap:
                yields.append((other, low - gap))
            elif not left and x < high + gap:
                yields.append((other, high + gap))
        for other, target in yields:
            path = (min(positions[other], target), max(positions[other], target))
            if not self._clear_of_others(other, path, positions, exclude=crane):
                return Clearance(False)
        return Clearance(True, tuple(yields))

    def _clear_of_others(
        self, crane: str, span: Span, positions: dict[str, float], exclude: str
    ) -> bool:
        for other in self.order:
            if other in (crane, exclude):
                continue
            left = self.index(other) < self.index(crane)
            gap = self._gap(crane, other)
            occupied = self.reserved.get(other, (positions[other], positions[other]))
            clear = occupied[1] + gap <= span[0] if left else span[1] + gap <= occupied[0]
            if not clear:
                return False
        return True

    def reserve(self, crane: str, span: Span) -> None:
        self.reserved[crane] = span

    def free(self, crane: str) -> None:
        self.reserved.pop(crane, None)

    def check_separation(self, positions: dict[str, float], when: str) -> None:
        """Raise ``RailConflict`` unless neighbours keep order and separation."""
        for left, right in zip(self.order, self.order[1:], strict=False):
            if positions[right] - positions[left] < self.separation_mm - 1e-6:
                raise RailConflict(
                    f"{when}: {left} at x={positions[left]:.0f} and {right} at "
                    f"x={positions[right]:.0f} are closer than {self.separation_mm:.0f} mm"
                )
