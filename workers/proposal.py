"""Activity proposals (paper eq. 4), streaming: the intervals in which a crane stands still.

A proposal of crane e is a run of consecutive fixes with every step on the floorplan no longer
than theta, ``||s_t' - s_t'+1|| <= theta`` for t' in [t_start, t_end - 1]. It is finalized at
the first fix that moves further (t_end + 1), and only then, as the paper does; the classifier
of issue 5 then labels it grasp, release or none. Displacement is measured in x and y, on the
floorplan (the paper's s); the hoist moving up and down while the crane stands is the grasp
itself, not a move.

``ProposalTracker.update(position)`` takes each crane's ``CranePosition`` telemetry in time
order and returns the proposal it closes, if any. Only fixes seen by a camera count:
``predicted`` positions (the last fix repeated while no camera sees the crane) are evidence of
nothing, so they neither extend nor break a run. After longer than ``max_gap_s`` (``MAX_GAP_S``)
without a real fix, the run goes on only if the crane reappears within ``reappear_mm``
(``REAPPEAR_MM``) of where it vanished, and within ``max_occlusion_s`` (``MAX_OCCLUSION_S``):
a crane handling inside a furnace or at the press is hidden for half a minute and comes out
where it went in, and that hidden stretch is the handling. Otherwise the run ends at its last
real fix. A run of a single fix is no interval and is dropped. ``open_run(crane)`` shows the
run still growing, for recognition that classifies before the crane moves again;
``close_all()`` ends every run (end of stream).

Pure: no I/O, no clock; times come from the telemetry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime

from backend.domain.events import CranePosition

MAX_GAP_S = 10.0
"""How long a crane may go unseen inside one stationary interval. A crane lowering its gripper
at the far side of the yard drops out of detection for a few frames at a time (on the twin's
paper-1001 day a third of the fixes of its releases were predicted); with a 3 s limit those
releases fell apart into pieces too short to classify. A crane that moved while unseen breaks
the run anyway at its next fix, further than theta from the last."""


MAX_OCCLUSION_S = 120.0
"""The longest a crane may be hidden inside one stationary interval. On the twin's paper days
a crane reaching into a furnace vanishes for 30-40 s (its trolley drives in at y = 19.5 m, out
of every camera's sight, and back); a few minutes unseen is no handling the clips can show."""
REAPPEAR_MM = 2500.0
"""How near where it vanished a hidden crane must reappear for its run to go on: the trolley
vanishes going in and reappears coming out, a metre or so apart, and one camera alone puts it
within a metre more (a crane that drove elsewhere while hidden reappears metres away)."""


class ProposalError(ValueError):
    """Telemetry that cannot be taken in order (names the crane and the times)."""


@dataclass(frozen=True)
class Proposal:
    crane: str
    start: datetime
    end: datetime
    fixes: tuple[CranePosition, ...]
    """The stationary fixes, first to last (seen by a camera; predicted ones left out)."""
    hidden: tuple[tuple[datetime, datetime], ...] = ()
    """The stretches over which the crane was hidden longer than ``max_gap_s`` and reappeared
    where it vanished (the last fix before, the first after), in time order."""

    @property
    def longest_hidden(self) -> tuple[datetime, datetime] | None:
        """The longest hidden stretch (the earliest of equals), if any."""
        if not self.hidden:
            return None
        return max(self.hidden, key=lambda span: (span[1] - span[0], -span[0].timestamp()))

    @property
    def duration_s(self) -> float:
        return (self.end - self.start).total_seconds()


@dataclass
class _Run:
    fixes: list[CranePosition] = field(default_factory=list)
    hidden: list[tuple[datetime, datetime]] = field(default_factory=list)

    @property
    def last(self) -> CranePosition:
        return self.fixes[-1]


class ProposalTracker:
    def __init__(
        self,
        theta_mm: float,
        *,
        max_gap_s: float = MAX_GAP_S,
        max_occlusion_s: float = MAX_OCCLUSION_S,
        reappear_mm: float = REAPPEAR_MM,
    ) -> None:
        if not theta_mm > 0:
            raise ValueError(f"theta must be positive, got {theta_mm}")
        for name, value in (
            ("max_gap_s", max_gap_s),
            ("max_occlusion_s", max_occlusion_s),
            ("reappear_mm", reappear_mm),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        self.theta_mm = theta_mm
        self.max_gap_s = max_gap_s
        self.max_occlusion_s = max(max_occlusion_s, max_gap_s)
        self.reappear_mm = reappear_mm
        self._runs: dict[str, _Run] = {}
        self._latest: dict[str, datetime] = {}

    def update(self, position: CranePosition) -> Proposal | None:
        """Take the crane's next fix; the proposal it finalizes, if any."""
        crane, now = position.crane, position.time
        latest = self._latest.get(crane)
        if latest is not None and now <= latest:
            raise ProposalError(
                f"{crane}: telemetry at {now.isoformat()} does not follow {latest.isoformat()}"
            )
        self._latest[crane] = now
        if position.quality == "predicted":
            return None
        run = self._runs.get(crane)
        if run is None:
            self._runs[crane] = _Run([position])
            return None
        gap = (now - run.last.time).total_seconds()
        step = math.hypot(position.x - run.last.x, position.y - run.last.y)
        stays = step <= self.theta_mm if gap <= self.max_gap_s else step <= self.reappear_mm
        if stays and gap <= self.max_occlusion_s:
            if gap > self.max_gap_s:
                run.hidden.append((run.last.time, now))
            run.fixes.append(position)
            return None
        self._runs[crane] = _Run([position])
        return _finished(crane, run)

    def open_run(self, crane: str) -> Proposal | None:
        """The crane's run still growing (two fixes or more), as a proposal so far."""
        run = self._runs.get(crane)
        return None if run is None else _finished(crane, run)

    def close_all(self) -> list[Proposal]:
        """End every run (the stream is over); the proposals they make, by crane."""
        closed = [_finished(crane, run) for crane, run in sorted(self._runs.items())]
        self._runs.clear()
        return [p for p in closed if p is not None]


def _finished(crane: str, run: _Run) -> Proposal | None:
    if len(run.fixes) < 2:
        return None
    return Proposal(crane, run.fixes[0].time, run.last.time, tuple(run.fixes), tuple(run.hidden))
