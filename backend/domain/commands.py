"""What an operator's command relies on, and whether the log has changed it since.

A command (register, dispatch, fail, recover) carries ``based_on``, the log position of the state
the operator was looking at. DESIGN.md principle 7: a command that no longer fits the state
gets 409, not a silent change. The rule, decided here:

    A command is stale if a fact appended after ``based_on`` derived an event that changes the
    FSM state (any type but ``None``) and names one of the command's subjects: the crane it
    fails or recovers, the workpiece it registers, dispatches or recovers the crane holding.

Derived events, not the facts, are compared because a fact names only its crane: a grasp by
crane-2 names WP14 only in the ``Grasp`` it derives, yet it changes what "recover crane-1 holding
WP14" relies on. ``None`` events are left out: a crane stopping without handling anything
changes no state, and a crane in Error keeps reporting such stops while the operator decides.
Telemetry is not in the log, so a crane merely moving never makes a command stale either.

Everything the rule misses (a fact about another subject that still makes the command
impossible) is caught by ``fsm.check`` against the state at the head, atomically with the
append.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from backend.domain.events import (
    CraneFailed,
    CraneRecovered,
    DerivedEvent,
    WorkpieceDispatched,
    WorkpieceRegistered,
)

CommandFact = WorkpieceRegistered | WorkpieceDispatched | CraneFailed | CraneRecovered
"""The recorded facts an operator's command produces."""


@dataclass(frozen=True, slots=True)
class Subjects:
    """The cranes and workpieces a command's validity depends on."""

    cranes: frozenset[str] = frozenset()
    workpieces: frozenset[str] = frozenset()


def subjects_of(fact: CommandFact) -> Subjects:
    if isinstance(fact, WorkpieceRegistered | WorkpieceDispatched):
        return Subjects(workpieces=frozenset({fact.workpiece}))
    if isinstance(fact, CraneRecovered) and fact.workpiece is not None:
        return Subjects(frozenset({fact.crane}), frozenset({fact.workpiece}))
    return Subjects(cranes=frozenset({fact.crane}))


def changes(derived: Iterable[DerivedEvent], subjects: Subjects) -> list[DerivedEvent]:
    """The state-changing events among ``derived`` that name one of ``subjects``."""
    return [
        event
        for event in derived
        if event.type != "None"
        and (
            (event.crane is not None and event.crane in subjects.cranes)
            or (event.workpiece is not None and event.workpiece in subjects.workpieces)
        )
    ]
