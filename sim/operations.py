"""Shop operations: the twin's job scheduler, a seeded, deterministic discrete-time simulation.

The paper's shop (section 4.1): raw workpieces arrive in the yard, are heated in furnaces,
forged, cooled, possibly reheated and forged again, and leave; two overhead cranes on one rail
set do every transfer, one workpiece at a time, and one crane does most of the work (Table 8:
about nine times the other's). ``simulate`` runs a scenario on a site at the scenario's frame
rate (1 FPS by default) and returns one ``sim.state.ShopSnapshot`` per step plus the exact
ground truth (``sim.truth``).

Each step: workpieces due arrive (registered: ``Incoming``); workpieces whose dwell is over get
a transfer job to a free place of their route's next kind (a workpiece at the forging station
whose next place is full goes to the yard meanwhile); jobs go to their drawn crane (the work
split), or to the crane that can reach both ends, or, after waiting long, to an idle crane; a
crane with no job parks at home. Rails are reserved per program (``sim.rails``), so the cranes
never come within the separation, which is checked at every step. Furnace doors slide open when
a crane heads for them and close when it has left (``DoorSnapshot.open_fraction``).

Temperatures follow Newton's law of cooling, dT/dt = -(T - T_env) / tau, in closed form
between changes: inside a furnace T_env is the furnace's set point and tau the heating time
constant; elsewhere T_env is the shop air and tau grows with the diameter (a thick bar keeps
its heat longer).

The only randomness is two ``numpy.random.Generator`` streams seeded with the seed (one for the
arrival times, one for everything else), drawn in a fixed order: the same seed gives the same
day, step for step, and a shorter run is the beginning of a longer one.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from backend.domain.site import Site
from backend.domain.timestamps import from_ms, to_ms
from sim.crane_agent import CraneAgent, Instruction, Move, Program, Wait
from sim.handling import Handlers, Planner, draw
from sim.places import Place, layout_places
from sim.rails import RailSet
from sim.scenario import Route, Scenario, ScenarioError
from sim.state import CraneSnapshot, DoorSnapshot, ShopSnapshot, WorkpieceSnapshot
from sim.truth import Handling, Registration, Truth, WorkpieceSample, build_truth


@dataclass
class _Heat:
    """Newtonian temperature since the last change: T(t) = env + (T0 - env) exp(-(t - t0)/tau)."""

    since_s: float
    start_c: float
    env_c: float
    tau_s: float

    def at(self, t_s: float) -> float:
        return self.env_c + (self.start_c - self.env_c) * math.exp(
            -(t_s - self.since_s) / self.tau_s
        )


@dataclass
class _Workpiece:
    piece_id: str
    length_mm: float
    diameter_mm: float
    route: Route
    heat: _Heat
    place: Place | None = None
    next_stop: int = 0
    ready_k: int = 0
    crane: str | None = None
    has_job: bool = False


@dataclass
class _Job:
    number: int
    piece: _Workpiece
    source: Place
    target: Place
    crane: str
    created_k: int
    advances_route: bool = True


@dataclass
class _Shop:
    """Mutable state of one run (private to ``simulate``)."""

    scenario: Scenario
    site: Site
    rng: np.random.Generator
    step_s: float
    places: tuple[Place, ...]
    agents: dict[str, CraneAgent]
    rails: dict[str, RailSet]
    homes: dict[str, tuple[float, float, float]]
    planner: Planner
    furnace_c: dict[str, float]
    occupied: dict[str, str] = field(default_factory=dict)
    """place id -> workpiece id (resting there or on its way)."""
    pieces: dict[str, _Workpiece] = field(default_factory=dict)
    jobs: list[_Job] = field(default_factory=list)
    doors: dict[str, float] = field(default_factory=dict)
    door_holders: dict[str, set[str]] = field(default_factory=dict)
    handlings: list[Handling] = field(default_factory=list)
    registrations: list[Registration] = field(default_factory=list)
    samples: list[WorkpieceSample] = field(default_factory=list)
    job_count: int = 0
    current_k: int = 0
    current_time: datetime | None = None


@dataclass(frozen=True)
class Simulation:
    """One run: a snapshot per step and the ground truth."""

    scenario: Scenario
    site: Site
    seed: int
    step_s: float
    snapshots: tuple[ShopSnapshot, ...]
    truth: Truth


def simulate(
    scenario: Scenario, site: Site, seed: int, duration_s: float | None = None
) -> Simulation:
    """Run ``scenario`` on ``site`` for ``duration_s`` (default: the scenario's) from ``seed``."""
    duration = scenario.duration_s if duration_s is None else duration_s
    step_s = 1.0 / scenario.fps
    steps = max(1, math.floor(duration / step_s + 1e-9))
    shop = _setup(scenario, site, seed, step_s)
    # arrivals from their own stream, so that a shorter run is a prefix of a longer one
    arrivals = _arrival_steps(scenario, np.random.default_rng([seed, 1]), steps, step_s)
    start_ms = to_ms(scenario.start_time)
    snapshots: list[ShopSnapshot] = []
    crane_track: list[tuple[datetime, tuple[CraneSnapshot, ...], tuple[str, ...]]] = []
    for k in range(steps):
        time = from_ms(start_ms + round(k * step_s * 1000))
        shop.current_k, shop.current_time = k, time
        while arrivals and arrivals[0] <= k:
            if not _arrive(shop, k, time):
                break
            arrivals.pop(0)
        _create_jobs(shop, k)
        _assign(shop, k)
        for agent in shop.agents.values():
            agent.step(k)
        _move_doors(shop)
        for rail in shop.rails.values():
            rail.check_separation({c: shop.agents[c].x for c in rail.order}, f"step {k}")
        snapshot = _snapshot(shop, k, time)
        snapshots.append(snapshot)
        crane_track.append((time, snapshot.cranes, tuple(a.doing for a in shop.agents.values())))
        for piece in snapshot.workpieces:
            if piece.where == "carried":
                shop.samples.append(_sample(shop, time, shop.pieces[piece.workpiece_id], "carried"))
    truth = build_truth(
        crane_track,
        shop.handlings,
        shop.registrations,
        shop.samples,
        _theta_per_step(site, step_s),
    )
    return Simulation(scenario, site, seed, step_s, tuple(snapshots), truth)


def _setup(scenario: Scenario, site: Site, seed: int, step_s: float) -> _Shop:
    rng = np.random.default_rng([seed, 0])
    spec = scenario.cranes
    limits = spec.kinematics.limits()
    ids = site.crane_ids
    homes_x = {
        crane: spec.home_x_mm.get(
            crane,
            spec.rail_x_mm.min
            + (spec.rail_x_mm.max - spec.rail_x_mm.min) * i / max(1, len(ids) - 1),
        )
        for i, crane in enumerate(ids)
    }
    park_y = float(np.median(scenario.places.yard_y_mm))
    homes = {c: (x, park_y, spec.travel_height_mm) for c, x in homes_x.items()}
    rails: dict[str, RailSet] = {}
    for rail_id in sorted({c.rail for c in site.cranes}):
        members = sorted((c.id for c in site.cranes if c.rail == rail_id), key=lambda c: homes_x[c])
        rail = RailSet(
            tuple(members), spec.rail_x_mm.min, spec.rail_x_mm.max, spec.min_separation_mm
        )
        for crane in members:
            if not rail.can_reach(crane, homes_x[crane]):
                raise ScenarioError(
                    f"{crane}'s home x={homes_x[crane]:g} is outside its reach {rail.reach(crane)}"
                )
        rails[rail_id] = rail
    rail_of = {c.id: rails[c.rail] for c in site.cranes}
    agents = {
        c: CraneAgent(c, homes[c], scenario.handling.empty_tong_opening_mm, limits, step_s)
        for c in ids
    }
    places = layout_places(site, scenario)
    for place in places:
        if not any(rail_of[c].can_reach(c, place.x_mm) for c in ids):
            raise ScenarioError(f"no crane can reach place {place.place_id} at x={place.x_mm:g}")
    furnace_c = {door.id: draw(rng, scenario.thermal.furnace_c) for door in site.furnace_doors}
    shop = _Shop(
        scenario,
        site,
        rng,
        step_s,
        places,
        agents,
        rails,
        homes,
        Planner(scenario, limits, step_s, _theta_per_step(site, step_s)),
        furnace_c,
    )
    shop.doors = {door.id: 0.0 for door in site.furnace_doors}
    shop.door_holders = {door.id: set() for door in site.furnace_doors}
    return shop


def _theta_per_step(site: Site, step_s: float) -> float:
    """Eq. 4's theta is a displacement per frame at the paper's 1 FPS; per step it scales."""
    return site.thresholds.theta_mm * step_s


def _rail(shop: _Shop, crane: str) -> RailSet:
    rail_id = next(c.rail for c in shop.site.cranes if c.id == crane)
    return shop.rails[rail_id]


def _arrival_steps(
    scenario: Scenario, rng: np.random.Generator, steps: int, step_s: float
) -> list[int]:
    spec = scenario.arrivals
    horizon = steps * step_s
    times: list[float] = []
    if spec.per_period is not None:
        start = 0.0
        while start < horizon:
            times += sorted(
                start + float(t) for t in rng.uniform(0, spec.window_s, spec.per_period)
            )
            start += spec.period_s
    else:
        assert spec.interarrival_s is not None
        t = draw(rng, spec.interarrival_s)
        while t < horizon:
            times.append(t)
            t += draw(rng, spec.interarrival_s)
    return [math.ceil(t / step_s) for t in times if math.ceil(t / step_s) < steps]


def _free(shop: _Shop, kind: str, reachable_from: Place | None = None) -> list[Place]:
    free = [p for p in shop.places if p.kind == kind and p.place_id not in shop.occupied]
    if reachable_from is None:
        return free
    return [p for p in free if _cranes_for(shop, reachable_from, p)]


def _cranes_for(shop: _Shop, source: Place, target: Place) -> list[str]:
    return [
        c
        for c in shop.agents
        if _rail(shop, c).can_reach(c, source.x_mm) and _rail(shop, c).can_reach(c, target.x_mm)
    ]


def _arrive(shop: _Shop, k: int, time: datetime) -> bool:
    free = _free(shop, "yard")
    if not free:
        return False
    scenario, rng = shop.scenario, shop.rng
    place = free[int(rng.integers(len(free)))]
    weights = np.array([r.weight for r in scenario.routes])
    route = scenario.routes[int(rng.choice(len(weights), p=weights / weights.sum()))]
    number = scenario.arrivals.first_number + len(shop.registrations)
    length = round(draw(rng, scenario.sizes.length_mm), -1)
    diameter = round(draw(rng, scenario.sizes.diameter_mm), -1)
    heat = _cooling(shop, diameter, k, scenario.thermal.ambient_c)  # raw steel at shop air
    piece = _Workpiece(f"WP{number}", length, diameter, route, heat, place)
    piece.ready_k = k + math.ceil(draw(rng, route.arrival_dwell_s) / shop.step_s)
    shop.pieces[piece.piece_id] = piece
    shop.occupied[place.place_id] = piece.piece_id
    x, y, z = _centre(place, piece)
    shop.registrations.append(Registration(time, piece.piece_id, x, y, z))
    shop.samples.append(_sample(shop, time, piece, "placed"))
    return True


def _cooling(shop: _Shop, diameter_mm: float, k: int, start_c: float) -> _Heat:
    """Newtonian cooling in the shop air from ``start_c`` at step ``k``."""
    thermal = shop.scenario.thermal
    tau_s = thermal.cooling_tau_s_per_mm * diameter_mm
    return _Heat(k * shop.step_s, start_c, thermal.ambient_c, tau_s)


def _centre(place: Place, piece: _Workpiece) -> tuple[float, float, float]:
    return (place.x_mm, place.y_mm, place.surface_z_mm + piece.diameter_mm / 2)


def _create_jobs(shop: _Shop, k: int) -> None:
    due = [
        p for p in shop.pieces.values() if not p.has_job and p.place is not None and p.ready_k <= k
    ]
    for piece in sorted(due, key=lambda p: p.ready_k):  # longest waiting first (stable: by arrival)
        assert piece.place is not None
        kind = piece.route.stops[piece.next_stop].kind
        source = piece.place
        free = _free(shop, kind, source)
        advances = True
        if not free and source.kind == "forging":
            free, advances = _free(shop, "yard", source), False
        if not free:
            continue
        target = free[int(shop.rng.integers(len(free)))]
        shop.occupied[target.place_id] = piece.piece_id
        piece.has_job = True
        shop.job_count += 1
        crane = _draw_crane(shop, _cranes_for(shop, source, target))
        shop.jobs.append(_Job(shop.job_count, piece, source, target, crane, k, advances))


def _draw_crane(shop: _Shop, able: list[str]) -> str:
    split = shop.scenario.cranes.work_split
    weights = np.array([max(0.0, split.get(c, 0.0)) for c in able])
    if weights.sum() <= 0:
        weights = np.ones(len(able))
    return able[int(shop.rng.choice(len(able), p=weights / weights.sum()))]


def _assign(shop: _Shop, k: int) -> None:
    patience = shop.scenario.cranes.reassign_after_s
    for job in list(shop.jobs):
        agent = shop.agents[job.crane]
        if agent.busy and (k - job.created_k) * shop.step_s >= patience:
            idle = [c for c in _cranes_for(shop, job.source, job.target) if not shop.agents[c].busy]
            if idle:
                job.crane = idle[0]
                agent = shop.agents[job.crane]
        if not agent.busy and _start_job(shop, job):
            shop.jobs.remove(job)
    for crane, agent in shop.agents.items():
        if not agent.busy:  # no job it can start now: go home rather than stand at the place
            instructions, points = shop.planner.park(
                agent.point, shop.homes[crane], _rail(shop, crane).reach(crane)
            )
            if instructions:
                _launch(shop, crane, instructions, points)


def _start_job(shop: _Shop, job: _Job) -> bool:
    crane, piece = job.crane, job.piece
    agent = shop.agents[crane]
    rail = _rail(shop, crane)
    handlers = Handlers(
        grasp=lambda: _grasp(shop, job),
        release=lambda: _release(shop, job),
        open_door=lambda door: _hold_door(shop, door, crane, True),
        close_door=lambda door: _hold_door(shop, door, crane, False),
        door_open=lambda door: shop.doors[door] >= 1.0,
    )
    state = shop.rng.bit_generator.state
    instructions, points = shop.planner.job(
        agent.point,
        job.source,
        job.target,
        piece.diameter_mm,
        rail.reach(crane),
        handlers,
        shop.rng,
    )
    if not _launch(shop, crane, instructions, points):
        shop.rng.bit_generator.state = state  # not started: the same draws come next time
        return False
    return True


def _launch(
    shop: _Shop,
    crane: str,
    instructions: list[Instruction],
    points: list[tuple[float, float, float]],
) -> bool:
    """Reserve the rails for a program, make idle neighbours yield, and start it."""
    rail = _rail(shop, crane)
    span = (min(p[0] for p in points), max(p[0] for p in points))
    positions = {c: shop.agents[c].x for c in rail.order}
    clearance = rail.request(crane, span, positions)
    if not clearance.granted:
        return False
    rail.reserve(crane, span)
    yielding = {other for other, _ in clearance.yields}

    def yielded(other: str) -> None:
        rail.free(other)
        yielding.discard(other)

    for other, target_x in clearance.yields:
        agent = shop.agents[other]
        rail.reserve(other, (min(agent.x, target_x), max(agent.x, target_x)))
        target = (target_x, agent.y, shop.scenario.cranes.travel_height_mm)
        agent.run(iter([Move(target, "yield", target[2])]), functools.partial(yielded, other))

    def program() -> Program:
        yield Wait(lambda: not yielding, "rail-wait")
        yield from instructions

    shop.agents[crane].run(program(), lambda: rail.free(crane))
    return True


def _hold_door(shop: _Shop, door: str, crane: str, hold: bool) -> None:
    if hold:
        shop.door_holders[door].add(crane)
    else:
        shop.door_holders[door].discard(crane)


def _move_doors(shop: _Shop) -> None:
    rate = shop.step_s / shop.scenario.doors.travel_s
    for door, fraction in shop.doors.items():
        if shop.door_holders[door]:
            shop.doors[door] = min(fraction + rate, 1.0)
        else:
            shop.doors[door] = max(fraction - rate, 0.0)


def _time(shop: _Shop) -> datetime:
    assert shop.current_time is not None
    return shop.current_time


def _grasp(shop: _Shop, job: _Job) -> None:
    agent = shop.agents[job.crane]
    piece = job.piece
    k, time = shop.current_k, _time(shop)
    assert agent.holding is None, f"{job.crane} already holds {agent.holding}"
    agent.holding = piece.piece_id
    piece.crane = job.crane
    piece.place = None
    del shop.occupied[job.source.place_id]
    if job.source.door is not None:
        piece.heat = _cooling(shop, piece.diameter_mm, k, piece.heat.at(k * shop.step_s))
    shop.handlings.append(Handling(time, job.crane, "grasp", piece.piece_id, *agent.point))


def _release(shop: _Shop, job: _Job) -> None:
    agent = shop.agents[job.crane]
    piece = job.piece
    k, time = shop.current_k, _time(shop)
    agent.holding = None
    piece.crane = None
    piece.has_job = False
    target = job.target
    dispatched = target.kind == "exit"
    shop.handlings.append(
        Handling(time, job.crane, "release", piece.piece_id, *agent.point, dispatched=dispatched)
    )
    if dispatched:
        del shop.occupied[target.place_id]
        del shop.pieces[piece.piece_id]
        piece.place = target
        shop.samples.append(_sample(shop, time, piece, "dispatched"))
        return
    piece.place = target
    stop = piece.route.stops[piece.next_stop]
    if job.advances_route:
        piece.next_stop += 1
        piece.ready_k = k + math.ceil(draw(shop.rng, stop.dwell_s) / shop.step_s)
    else:
        piece.ready_k = k + math.ceil(60 / shop.step_s)
    if target.door is not None:
        temperature = piece.heat.at(k * shop.step_s)
        piece.heat = _Heat(
            k * shop.step_s,
            temperature,
            shop.furnace_c[target.door.id],
            shop.scenario.thermal.heating_tau_s,
        )
    shop.samples.append(_sample(shop, time, piece, "placed"))


def _sample(shop: _Shop, time: datetime, piece: _Workpiece, state: str) -> WorkpieceSample:
    x, y, z = _position(shop, piece)
    t_s = (to_ms(time) - to_ms(shop.scenario.start_time)) / 1000
    return WorkpieceSample(
        time,
        piece.piece_id,
        state,
        x,
        y,
        z,
        z - piece.diameter_mm / 2,
        piece.place.place_id if piece.place is not None and state != "carried" else None,
        piece.crane,
        round(piece.heat.at(t_s), 1),
    )


def _position(shop: _Shop, piece: _Workpiece) -> tuple[float, float, float]:
    if piece.crane is not None:
        return shop.agents[piece.crane].point
    assert piece.place is not None
    return _centre(piece.place, piece)


def _snapshot(shop: _Shop, k: int, time: datetime) -> ShopSnapshot:
    cranes = tuple(
        CraneSnapshot(a.crane_id, a.x, a.y, a.z, a.opening_mm, a.holding)
        for a in shop.agents.values()
    )
    t_s = k * shop.step_s
    pieces = []
    for piece in shop.pieces.values():
        x, y, z = _position(shop, piece)
        pieces.append(
            WorkpieceSnapshot(
                piece.piece_id,
                x,
                y,
                z - piece.diameter_mm / 2,
                piece.length_mm,
                piece.diameter_mm,
                0.0,
                piece.heat.at(t_s),
                "carried" if piece.crane is not None else "placed",
            )
        )
    doors = tuple(DoorSnapshot(door, fraction) for door, fraction in shop.doors.items())
    return ShopSnapshot(time, cranes, tuple(pieces), doors)
