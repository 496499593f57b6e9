"""Activity proposals (paper eq. 4), streaming: the intervals in which a crane stands still.

A proposal of crane e is a run of consecutive fixes with every step on the floorplan no longer
than theta, ``||s_t' - s_t'+1|| <= theta`` for t' in [t_start, t_end - 1]. It is finalized at
the first fix that moves further (t_end + 1), and only then, as the paper does; the classifier
of issue 5 then labels it grasp, release or none. Displacement is measured in x and y, on the
floorplan (the paper's s); the hoist moving up and down while the crane stands is the grasp
itself, not a move.

``ProposalTracker.update(position)`` takes each crane's ``CranePosition`` telemetry in time
order and returns the proposals it closes (none or one; more only when a suspended run, below,
ends). Only fixes seen by a camera count:
``predicted`` positions (the last fix repeated while no camera sees the crane) are evidence of
nothing, so they neither extend nor break a run. After longer than ``max_gap_s`` (``MAX_GAP_S``)
without a real fix, the run goes on only if the crane reappears within ``reappear_mm``
(``REAPPEAR_MM``) of where it vanished, and within ``max_occlusion_s`` (``MAX_OCCLUSION_S``):
a crane handling inside a furnace or at the press is hidden for half a minute and comes out
where it went in, and that hidden stretch is the handling. Otherwise the run ends at its last
real fix. A run of a single fix is no interval and is dropped. ``open_run(crane)`` shows the
run still growing, for recognition that classifies before the crane moves again;
``close_all()`` ends every run (end of stream).

A one-view fix far away while the crane is hidden does not end its run at once. While a crane
is inside a furnace, the pose model may see a weak false crane where it parks (its parking
place is empty) and the localizer may give it to the hidden crane; on the twin's handling-201
day that ended three of crane-1's furnace releases. So when a run's crane has been hidden
longer than ``max_gap_s`` and its next fix is a ``single_view`` one further than
``reappear_mm``, the run is suspended, and the fixes elsewhere collect in a tentative run:

- if the crane reappears within ``reappear_mm`` of where it vanished, within
  ``max_occlusion_s``, the fixes elsewhere were not the crane: they become the run's
  ``outliers`` (their crops are no clip of it) and the run goes on;
- at a ``multi_view`` fix elsewhere, or once ``max_occlusion_s`` has passed, the crane really
  left: the suspended run is finalized, with any stand the tentative fixes made meanwhile, and
  the tentative run is the crane's run.

A suspended run closes at most ``max_occlusion_s`` late, and only when it ended hidden.

Passages (``passages=True``; the pipeline's reach-in rule asks for them): a crane can also go in
unseen and come out unseen. At the twin's press, seen only by the far camera, a crane driving in
from where it parks drops out of sight metres before the press and is back in sight metres after
it, still driving; no run holds its hidden stretch. So where a run ends (or a suspended one is
finalized) because its crane reappeared further than ``reappear_mm`` from where it vanished,
after longer than ``max_gap_s`` and within ``max_occlusion_s``, the tracker also returns that
hidden stretch as a proposal of its own, marked ``passage``: two fixes, the last before and the
first after, hidden between them. It is no stand by eq. 4; what it may be is for the caller to
say (the pipeline's reach-in rule takes it where one of its ends stands before a region a crane
reaches into).

Eq. 4 is applied to each crane's smoothed track, not to its raw fixes: each fix's point is the
median, in x and in y, of the crane's last ``smoothing_fixes`` (``SMOOTHING_FIXES``) seen fixes.
Every test above (the step against theta, reappearing, suspending) compares those points; the
proposals keep the raw fixes. The median spans a hidden stretch too: a crane coming out of a
furnace is judged first by where it stood before it went in, and a crane that drove elsewhere
while hidden breaks its run once most of the window is the new place (two fixes late). With 1
it is the paper's eq. 4 on the raw fixes.

Pure: no I/O, no clock; times come from the telemetry.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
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


SMOOTHING_FIXES = 5
"""The default of the site's ``thresholds.stillness_median_fixes``: how many of a crane's latest
fixes its point for eq. 4 is the median of. One camera alone places a crane with metres of
jitter along its line of sight, and more while the hoist moves (its height is then held at the
last multi-view one). On the twin's paper-1002 day, one-view steps over theta broke most stands
apart: 10 of its 30 true handlings lay inside one stand of four fixes or more with eq. 4 on the
raw fixes, 24 with the median of 5 (18 with 3, 23 with 7; ad hoc replays of the day's
telemetry). The median lags a stop's start and end by two fixes, and one stray fix moves it
not at all."""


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
    outliers: tuple[datetime, ...] = ()
    """Times of fixes left out: seen far away while the crane was hidden, before it came back
    (module docstring). Nothing of the crane was seen at those times."""
    passage: bool = False
    """A hidden stretch between two places, not a stand (module docstring, passages): its fixes
    are the last before and the first after, and ``hidden`` is the stretch between them."""

    @property
    def longest_hidden(self) -> tuple[datetime, datetime] | None:
        """The longest hidden stretch (the earliest of equals), if any."""
        if not self.hidden:
            return None
        return max(self.hidden, key=lambda span: (span[1] - span[0], -span[0].timestamp()))

    @property
    def duration_s(self) -> float:
        return (self.end - self.start).total_seconds()


@dataclass(frozen=True)
class _Fix:
    """A fix, and the crane's smoothed point at it (module docstring)."""

    raw: CranePosition
    x: float
    y: float

    @property
    def time(self) -> datetime:
        return self.raw.time


@dataclass
class _Run:
    fixes: list[_Fix] = field(default_factory=list)
    hidden: list[tuple[datetime, datetime]] = field(default_factory=list)
    outliers: list[datetime] = field(default_factory=list)

    @property
    def last(self) -> _Fix:
        return self.fixes[-1]


@dataclass
class _Suspended:
    """A run whose hidden crane was seen far away by one view (module docstring)."""

    run: _Run
    tentative: _Run
    """The fixes elsewhere since, as a run of their own."""
    elsewhere: _Fix
    """The first of them (the first after the crane vanished)."""
    closed: list[Proposal] = field(default_factory=list)
    """Tentative runs already ended: proposals only if the crane really left."""

    def aside(self) -> list[datetime]:
        """The times of every fix seen elsewhere since the crane vanished."""
        return [f.time for p in self.closed for f in p.fixes] + [
            f.time for f in self.tentative.fixes
        ]


class ProposalTracker:
    def __init__(
        self,
        theta_mm: float,
        *,
        max_gap_s: float = MAX_GAP_S,
        max_occlusion_s: float = MAX_OCCLUSION_S,
        reappear_mm: float = REAPPEAR_MM,
        smoothing_fixes: int = SMOOTHING_FIXES,
        passages: bool = False,
    ) -> None:
        if not theta_mm > 0:
            raise ValueError(f"theta must be positive, got {theta_mm}")
        if smoothing_fixes < 1:
            raise ValueError(f"smoothing_fixes must be 1 or more, got {smoothing_fixes}")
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
        self.smoothing_fixes = smoothing_fixes
        self.passages = passages
        self._recent: dict[str, deque[CranePosition]] = {}
        self._runs: dict[str, _Run] = {}
        self._suspended: dict[str, _Suspended] = {}
        self._latest: dict[str, datetime] = {}

    def update(self, position: CranePosition) -> tuple[Proposal, ...]:
        """Take the crane's next fix; the proposals it finalizes (usually none or one)."""
        crane, now = position.crane, position.time
        latest = self._latest.get(crane)
        if latest is not None and now <= latest:
            raise ProposalError(
                f"{crane}: telemetry at {now.isoformat()} does not follow {latest.isoformat()}"
            )
        self._latest[crane] = now
        if position.quality == "predicted":
            return ()
        fix = self._smoothed(position)
        suspended = self._suspended.get(crane)
        if suspended is not None:
            return self._while_suspended(crane, suspended, fix)
        run = self._runs.get(crane)
        if run is None:
            self._runs[crane] = _Run([fix])
            return ()
        if self._suspends(run, fix):
            self._suspended[crane] = _Suspended(run, _Run([fix]), fix)
            del self._runs[crane]
            return ()
        closed = self._extend(run, fix)
        if closed is None:
            return ()
        self._runs[crane] = _Run([fix])
        return _present(_finished(crane, closed), self._passage(crane, closed.last, fix))

    def _smoothed(self, position: CranePosition) -> _Fix:
        """``position`` with the crane's point for eq. 4 (module docstring)."""
        recent = self._recent.setdefault(position.crane, deque(maxlen=self.smoothing_fixes))
        recent.append(position)
        return _Fix(
            position,
            statistics.median(p.x for p in recent),
            statistics.median(p.y for p in recent),
        )

    def _extend(self, run: _Run, position: _Fix) -> _Run | None:
        """Add ``position`` to ``run`` if the crane stayed (eq. 4, or came back after hiding);
        else leave the run as it was and return it: it has ended."""
        gap = (position.time - run.last.time).total_seconds()
        step = _distance(position, run.last)
        stays = step <= self.theta_mm if gap <= self.max_gap_s else step <= self.reappear_mm
        if stays and gap <= self.max_occlusion_s:
            if gap > self.max_gap_s:
                run.hidden.append((run.last.time, position.time))
            run.fixes.append(position)
            return None
        return run

    def _suspends(self, run: _Run, position: _Fix) -> bool:
        """Whether a one-view fix far off, after the crane was hidden, suspends its run."""
        gap = (position.time - run.last.time).total_seconds()
        return (
            position.raw.quality == "single_view"
            and self.max_gap_s < gap <= self.max_occlusion_s
            and _distance(position, run.last) > self.reappear_mm
        )

    def _while_suspended(
        self, crane: str, suspended: _Suspended, position: _Fix
    ) -> tuple[Proposal, ...]:
        vanished = suspended.run.last
        away_s = (position.time - vanished.time).total_seconds()
        if away_s <= self.max_occlusion_s and _distance(position, vanished) <= self.reappear_mm:
            # back where it vanished: what was seen elsewhere was not this crane
            run = suspended.run
            run.outliers.extend(suspended.aside())
            run.hidden.append((vanished.time, position.time))
            run.fixes.append(position)
            self._runs[crane] = run
            del self._suspended[crane]
            return ()
        tentative = suspended.tentative
        ended = self._extend(tentative, position)
        if ended is not None:
            suspended.tentative = _Run([position])
            if (done := _finished(crane, ended)) is not None:
                suspended.closed.append(done)
        if position.raw.quality != "multi_view" and away_s <= self.max_occlusion_s:
            return ()
        # it really left: the run it vanished from is over
        del self._suspended[crane]
        self._runs[crane] = suspended.tentative
        return self._left(crane, suspended)

    def _left(self, crane: str, suspended: _Suspended) -> tuple[Proposal, ...]:
        """The proposals of a suspended run whose crane really left: the run, the passage from
        where it vanished to where it was seen next, and the tentative runs ended meanwhile."""
        vanished = suspended.run.last
        return _present(
            _finished(crane, suspended.run),
            self._passage(crane, vanished, suspended.elsewhere),
            *suspended.closed,
        )

    def _passage(self, crane: str, vanished: _Fix, reappeared: _Fix) -> Proposal | None:
        """The hidden stretch between two places, if passages are asked for and the crane was
        hidden long enough for one (module docstring, passages)."""
        gap = (reappeared.time - vanished.time).total_seconds()
        if not self.passages or not self.max_gap_s < gap <= self.max_occlusion_s:
            return None
        if _distance(vanished, reappeared) <= self.reappear_mm:
            return None
        return Proposal(
            crane,
            vanished.time,
            reappeared.time,
            (vanished.raw, reappeared.raw),
            ((vanished.time, reappeared.time),),
            passage=True,
        )

    def open_run(self, crane: str) -> Proposal | None:
        """The crane's run still growing (two fixes or more), as a proposal so far; while it is
        suspended, the run it may come back to, with the fixes elsewhere as outliers."""
        suspended = self._suspended.get(crane)
        if suspended is not None:
            run = suspended.run
            return _finished(crane, _Run(run.fixes, run.hidden, run.outliers + suspended.aside()))
        current = self._runs.get(crane)
        return None if current is None else _finished(crane, current)

    def close_all(self) -> list[Proposal]:
        """End every run (the stream is over); the proposals they make, by crane. A suspended
        run ends as if its crane had left."""
        closed: list[Proposal | None] = []
        for crane in sorted(set(self._runs) | set(self._suspended)):
            suspended = self._suspended.get(crane)
            if suspended is not None:
                closed.extend(self._left(crane, suspended))
                closed.append(_finished(crane, suspended.tentative))
            else:
                closed.append(_finished(crane, self._runs[crane]))
        self._runs.clear()
        self._suspended.clear()
        self._recent.clear()
        return [p for p in closed if p is not None]


def _distance(a: _Fix, b: _Fix) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def _present(*proposals: Proposal | None) -> tuple[Proposal, ...]:
    return tuple(p for p in proposals if p is not None)


def _finished(crane: str, run: _Run) -> Proposal | None:
    if len(run.fixes) < 2:
        return None
    return Proposal(
        crane,
        run.fixes[0].time,
        run.last.time,
        tuple(f.raw for f in run.fixes),
        tuple(run.hidden),
        tuple(run.outliers),
    )
