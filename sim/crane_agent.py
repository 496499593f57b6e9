"""One overhead crane of the twin executing a program of motions, pauses and handlings.

A program is a generator of instructions - ``Move`` (a ``sim.kinematics.CraneMove``: hoist up,
travel, lower), ``Hold`` (stand still), ``Tongs`` (open or close), ``Wait`` (stand still until a
condition holds: a furnace door open, the rails clear) and ``Act`` (an instantaneous effect such
as the grasp itself). The crane runs on the simulation's step grid: every instruction starts on
a step and lasts a whole number of steps (a motion's duration is rounded up; the crane rests at
its target for the remainder), so handling instants fall on frames exactly.

``doing`` labels what the crane is up to at each step ("travel", "grasp", "release",
"loaded-stop", "idle-wait", "door-wait", "rail-wait", "parked", "yield"); the ground truth uses it
to say why a "none" interval happened.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from sim.kinematics import CraneLimits, CraneMove, Point3


@dataclass(frozen=True, slots=True)
class Move:
    target: Point3
    doing: str
    travel_z_mm: float | None = None
    """Height to travel at; None: stay at the higher of start and target height."""


@dataclass(frozen=True, slots=True)
class Hold:
    seconds: float
    doing: str


@dataclass(frozen=True, slots=True)
class Tongs:
    opening_mm: float
    seconds: float
    doing: str


@dataclass(frozen=True, slots=True)
class Wait:
    condition: Callable[[], bool]
    doing: str


@dataclass(frozen=True, slots=True)
class Act:
    effect: Callable[[], None]


Instruction = Move | Hold | Tongs | Wait | Act
Program = Iterator[Instruction]


@dataclass
class _Segment:
    start_k: int
    end_k: int
    doing: str
    move: CraneMove | None = None
    tongs_from_mm: float = 0.0
    tongs_to_mm: float = 0.0
    is_tongs: bool = False
    wait: Wait | None = None


class CraneAgent:
    """A crane's pose and the program it runs; ``step(k)`` advances it to step ``k``."""

    def __init__(
        self,
        crane_id: str,
        position: Point3,
        tong_opening_mm: float,
        limits: CraneLimits,
        step_s: float,
    ) -> None:
        self.crane_id = crane_id
        self.x, self.y, self.z = position
        self.opening_mm = tong_opening_mm
        self.limits = limits
        self.step_s = step_s
        self.holding: str | None = None
        self.doing = "parked"
        self.program: Program | None = None
        self.on_finish: Callable[[], None] | None = None
        self._segment: _Segment | None = None

    @property
    def point(self) -> Point3:
        return (self.x, self.y, self.z)

    @property
    def busy(self) -> bool:
        return self.program is not None

    def run(self, program: Program, on_finish: Callable[[], None]) -> None:
        """Start a program at the next ``step``; ``on_finish`` is called when it ends."""
        self.program = program
        self.on_finish = on_finish
        self._segment = None

    def _steps(self, seconds: float) -> int:
        return max(1, math.ceil(seconds / self.step_s - 1e-9))

    def step(self, k: int) -> None:
        """Bring the crane to its pose at step ``k`` (instructions due now are started)."""
        while self.program is not None and (self._segment is None or k >= self._segment.end_k):
            waiting = self._segment.wait if self._segment is not None else None
            if waiting is not None and not waiting.condition():
                assert self._segment is not None
                self._segment.end_k = k + 1
                break
            self._finish_segment()
            self._segment = self._next_segment(k)
        self._pose(k)

    def _finish_segment(self) -> None:
        segment = self._segment
        if segment is None:
            return
        if segment.move is not None:
            self.x, self.y, self.z = segment.move.end
        if segment.is_tongs:
            self.opening_mm = segment.tongs_to_mm
        self._segment = None

    def _next_segment(self, k: int) -> _Segment | None:
        assert self.program is not None
        for instruction in self.program:
            if isinstance(instruction, Act):
                instruction.effect()
                continue
            if isinstance(instruction, Move):
                travel = instruction.travel_z_mm
                if travel is None:
                    travel = max(self.z, instruction.target[2])
                move = CraneMove(self.point, instruction.target, travel, self.limits)
                steps = self._steps(move.duration_s) if move.duration_s > 0 else 0
                if steps == 0:
                    continue
                return _Segment(k, k + steps, instruction.doing, move=move)
            if isinstance(instruction, Hold):
                return _Segment(k, k + self._steps(instruction.seconds), instruction.doing)
            if isinstance(instruction, Tongs):
                return _Segment(
                    k,
                    k + self._steps(instruction.seconds),
                    instruction.doing,
                    tongs_from_mm=self.opening_mm,
                    tongs_to_mm=instruction.opening_mm,
                    is_tongs=True,
                )
            if instruction.condition():
                continue
            return _Segment(k, k + 1, instruction.doing, wait=instruction)
        finished = self.on_finish
        self.program = None
        self.on_finish = None
        self.doing = "parked"
        if finished is not None:
            finished()
        return None

    def _pose(self, k: int) -> None:
        segment = self._segment
        if segment is None:
            return
        self.doing = segment.doing
        t = (k - segment.start_k) * self.step_s
        if segment.move is not None:
            self.x, self.y, self.z = segment.move.at(t)
        if segment.is_tongs:
            span = (segment.end_k - segment.start_k) * self.step_s
            fraction = min(1.0, t / span)
            self.opening_mm = segment.tongs_from_mm + fraction * (
                segment.tongs_to_mm - segment.tongs_from_mm
            )
