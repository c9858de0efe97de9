"""The closed-loop controller: where the robot is, when to re-plan, what to replace, when to hold.

Sans-I/O: the stream asks it for segments (``next_spec``) and tells it what was sent, started,
executed and kept; the tracker's measurements come in through ``measured``, which answers with
what to do: nothing, ``Replace`` (re-planned: discard the board's segments from a sequence number
on, if any were sent) or ``HoldJob`` (the robot is beyond the hard limit, or no leg can be planned
from where it is). Times are Unix seconds, the tracker's clock, passed in.

**Where the robot is now.** A measurement is of its exposure; since then the robot has moved by
the segments the board executed meanwhile. The board executes its queue back to back, so each
segment sent has a modelled start and end (from START and the durations, its offset bounded by
every STATUS the board sends: ``executed``); the present position is the measurement plus each
sector's velocity, as the loop has learnt it (``SectorVelocities``), over the modelled time since
the exposure.

**When it re-plans** (``piezod.control.rule`` chooses the numbers):

* *deviation*: the switching point the robot is heading for (the present position plus the rest
  of the leg as commanded) is more than the threshold from the planned one;
* *switching point*: shortly before every switch, so that the next leg starts from where the
  robot will really be;
* *goal*: the robot has stopped at the end further than the tolerance from the goal.

A re-plan starts where the first segment not yet begun will start: the board keeps what it
executes meanwhile (``lead_s``), the rest is replaced.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_protocol import seq_add, seq_diff
from piezod.control.replan import PlannedLeg, Replanner
from piezod.errors import PiezodError
from piezod.segments import Calibration, SegmentSpec, split_duration_us


class Wait(enum.Enum):
    """What ``next_spec`` answers when the stream has nothing to send now but the job is not over."""

    WAIT = "wait"


WAIT = Wait.WAIT

#: how long executed segments are remembered, for measurements exposed while they ran (s)
HISTORY_S = 2.0
#: re-plans for the goal itself, at most, before the job ends where the robot is
MAX_GOAL_APPROACHES = 4
#: a board's report takes at most this long to reach the controller (s): what bounds its schedule from below
REPORT_DELAY_S = 0.002


@dataclass(frozen=True)
class ClosedLoopSettings:
    epsilon_um: float
    threshold_um: float
    hard_limit_um: float
    segment_us: int  # the longest segment: the grain at which queued motion can be replaced
    lead_s: float  # a re-plan keeps the segments that begin sooner than this
    queue_ahead_s: float  # excitation sent ahead of the board's execution
    legs_ahead: int = 3
    goal_tolerance_um: float = 1.0
    min_replan_interval_s: float = 0.02
    one_way_s: float = 0.001  # host to board, for the model of when a segment begins
    stall_s: float = 3.0  # no progress of ε along the curve for this long (while running) holds the job
    measurement_period_s: float = 0.01  # 1 / the tracker's rate


@dataclass(frozen=True)
class Replace:
    """Re-planned: the board's segments from ``from_seq`` on are to be discarded (None: none were sent)."""

    from_seq: int | None
    event: dict[str, object]


@dataclass(frozen=True)
class HoldJob:
    reason: str
    event: dict[str, object]


Decision = Replace | HoldJob | None


@dataclass
class _Entry:
    """One segment of the path being driven: what it commands, and when the board runs it (modelled)."""

    spec: SegmentSpec
    leg: PlannedLeg
    seq: int | None = None
    t_start: float = math.nan
    t_end: float = math.nan
    executed: bool = False

    @property
    def duration_s(self) -> float:
        return self.spec.duration_us / 1e6


@dataclass
class _Pending:
    """A re-plan waiting for the board to confirm which of its segments it kept."""

    from_seq: int
    legs: list[PlannedLeg]
    measured_at: float | None


class SectorVelocities:
    """Each sector's velocity as the loop measures it: what the calibration says, corrected by every pair of
    measurements the robot spent on that one sector.

    A robot whose sector points 4° off or runs 10 % fast strays from every leg by the same error, and the
    present position is predicted with it; learnt, it is neither. An exponential average (``GAIN``: about 40
    measurements) takes out the tracker's noise and the scatter of single segments; an observation further
    than ``GATE`` from what is learnt is taken for a bad measurement and left out, and the learnt velocity is
    kept within ``MAX_ERROR`` of the calibration's.
    """

    GAIN = 0.05
    MIN_SAMPLES = 10  # before this many, the calibration's velocity stands
    MAX_ERROR = 0.3  # relative to the calibration's speed
    GATE = 0.6  # an observation this far (relative) from what is learnt is a slip or a bad measurement

    def __init__(self, commanded: list[tuple[float, float]]) -> None:
        self.commanded = commanded
        self.learnt = list(commanded)
        self.samples = [0] * len(commanded)

    def observe(self, sector: int, velocity: tuple[float, float]) -> None:
        cx, cy = self.commanded[sector - 1]
        speed = math.hypot(cx, cy)
        lx, ly = self.learnt[sector - 1]
        # gated around what is learnt, not the calibration: a gate around the calibration would cut the tail
        # on the true side more than the other and hold the average back
        if speed <= 0 or math.hypot(velocity[0] - lx, velocity[1] - ly) > self.GATE * speed:
            return
        lx, ly = lx + self.GAIN * (velocity[0] - lx), ly + self.GAIN * (velocity[1] - ly)
        error = math.hypot(lx - cx, ly - cy)
        if error > self.MAX_ERROR * speed:
            lx, ly = cx + (lx - cx) * self.MAX_ERROR * speed / error, cy + (ly - cy) * self.MAX_ERROR * speed / error
        self.learnt[sector - 1] = (lx, ly)
        self.samples[sector - 1] += 1

    def velocity(self, sector: int) -> tuple[float, float]:
        index = sector - 1
        return self.learnt[index] if self.samples[index] >= self.MIN_SAMPLES else self.commanded[index]

    def directions_deg(self) -> list[float]:
        return [
            math.degrees(math.atan2(vy, vx)) % 360.0 for vx, vy in map(self.velocity, range(1, len(self.learnt) + 1))
        ]

    def as_dict(self) -> dict[str, list[float] | list[int]]:
        return {
            "directions_deg": self.directions_deg(),
            "speeds_um_s": [math.hypot(*self.velocity(j)) for j in range(1, len(self.learnt) + 1)],
            "samples": list(self.samples),
        }


@dataclass
class ClosedLoopStats:
    replans: int = 0
    truncations: int = 0
    goal_approaches: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)


class ClosedLoop:
    """One closed-loop job's controller; also the stream's source of segments."""

    def __init__(
        self,
        replanner: Replanner,
        calibration: Calibration,
        settings: ClosedLoopSettings,
        start_um: tuple[float, float],
        *,
        truncate: bool,
    ) -> None:
        self.replanner = replanner
        self.calibration = calibration
        self.settings = settings
        self.truncate = truncate  # the board takes TRUNCATE; else it is driven with a short queue
        self.stats = ClosedLoopStats()
        self.events: list[dict[str, object]] = []  # every re-plan, for the job's record
        self.on_event: Callable[[dict[str, object]], None] | None = None  # told of each re-plan as it is made
        self._timeline: deque[_Entry] = deque()  # sent, by sequence; executed ones kept for HISTORY_S
        self._upcoming: deque[_Entry] = deque()  # made, not sent
        self._legs: deque[PlannedLeg] = deque()  # planned, not yet made into segments
        self._next_leg = 1
        # legs as the robot drove them: runs of one sector (a re-plan that keeps the sector does not switch)
        self._legs_executed = 0
        self._last_executed_sector = 0
        self._started_at: float | None = None
        self._paused_at: float | None = None
        self._pending: _Pending | None = None
        self._foot_q: float | None = None
        self._reached = False
        self._last_replan = -math.inf
        self._switch_planned: set[int] = set()  # legs whose successor was re-planned at the switch
        self._finished = False
        self._holding = False
        self.last_estimate_um: tuple[float, float] | None = None  # where the robot is, by the last measurement
        self.deviation_um: float | None = None  # of the last measurement from the curve (its foot point's)
        self.worst_deviation_um: float | None = None  # of every measurement since the job started
        self.correction_latencies_s: list[float] = []  # measurement in → the re-plan's first segment sent
        self._decided_at: float | None = None
        self._estimated_at = math.nan
        self._offset_lo, self._offset_hi = -math.inf, math.inf  # bounds on the board's schedule offset (s)
        law = calibration.law
        self.velocities = SectorVelocities(
            [law.velocity_um_s(j, calibration.amplitude_v, calibration.frequency_hz) for j in range(1, law.sectors + 1)]
        )
        self._last_measured: tuple[float, float, float] | None = None  # t, x, y
        self._dead_s = calibration.dead_time_us / 1e6  # the board's switching time between two segments
        self._resumed = False
        self._kept_more: float | None = None  # the board kept more than a re-plan's cut: re-plan at its STATUS
        # the stall watch: the furthest along the curve the robot was measured, when, and the re-plans then
        self._best_arc, self._replans_then = -math.inf, 0
        self._progress_at: float | None = None
        self._plan_legs(start_um)

    # --- the stream's source ---------------------------------------------------------------------------

    def next_spec(self, now: float) -> SegmentSpec | Wait | None:
        """The next segment to send, WAIT (not now), or None (the job is done)."""
        if self._pending is not None or self._holding or self._kept_more is not None:
            return WAIT
        if not self._upcoming and not self._make_next_leg():
            if self._finished:
                return None
            return WAIT  # the end: the robot's last segments run while the goal is checked
        if self._queued_ahead_s(now) >= self.settings.queue_ahead_s:
            return WAIT
        return self._upcoming[0].spec

    def sent(self, seq: int, spec: SegmentSpec, now: float) -> None:
        entry = self._upcoming.popleft()
        if entry.spec is not spec:
            raise PiezodError("the stream sent a segment the controller did not give it")
        entry.seq = seq
        if self._decided_at is not None:
            self.correction_latencies_s.append(now - self._decided_at)
            if self.events:  # which segment carried the correction: for measuring it at the board
                self.events[-1].update(first_seq=seq, first_sent_at=now)
            self._decided_at = None
        if self._started_at is not None:
            previous = self._timeline[-1].t_end + self._dead_s if self._timeline else now
            entry.t_start = max(previous, now + self.settings.one_way_s)
            entry.t_end = entry.t_start + entry.duration_s
            if entry.t_start > previous:  # the board waits for it: its schedule starts again from here
                self._offset_lo, self._offset_hi = -math.inf, math.inf
        self._timeline.append(entry)

    def started(self, now: float) -> None:
        """START is on its way: the board begins its queue about now."""
        self._started_at = now
        t = now + self.settings.one_way_s
        for entry in self._timeline:
            entry.t_start, entry.t_end = t, t + entry.duration_s
            t = entry.t_end + self._dead_s

    def executed(self, done_seq: int, now: float, *, busy: bool = False) -> None:
        """The board's report: every segment up to ``done_seq`` executed, and (``busy``) the next one running.

        Keeps the model of the board's schedule honest. The board runs its queue back to back, so the
        model is right but for one offset c (the board's schedule = the model's + c), and each report
        bounds it: segment ``done_seq`` ended before the report arrived (c ≤ now − its end), and a busy
        board's next segment had not ended when the report left (c ≥ now − REPORT_DELAY_S − its end).
        Reports at all phases of the segments narrow the bounds to milliseconds; the model takes their
        middle. Bounds that contradict each other mean the schedule changed (the board waited for a
        segment): the newest report starts them afresh.
        """
        upper, lower = math.inf, -math.inf
        for entry in self._timeline:
            if entry.seq is None or math.isnan(entry.t_end):
                continue
            if _seq_after(entry.seq, done_seq):
                if busy:
                    lower = now - REPORT_DELAY_S - entry.t_end
                break
            if not entry.executed:
                entry.executed = True
                if entry.spec.sector != self._last_executed_sector:  # a switch: a leg as the robot drives it
                    self._last_executed_sector = entry.spec.sector
                    self._legs_executed += 1
            upper = now - entry.t_end
        lo, hi = max(self._offset_lo, lower), min(self._offset_hi, upper)
        if lo > hi:
            lo, hi = lower, upper
        # the middle of the bounds; with one bound only, as little as it asks
        shift = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else min(max(0.0, lo), hi)
        if shift:
            self._shift_all(shift)
        self._offset_lo, self._offset_hi = lo - shift, hi - shift
        if self._kept_more is not None:
            measured_at, self._kept_more = self._kept_more, None
            self._replan(now, self._end_of_timeline(now), "kept more", measured_at)
        while self._timeline and self._timeline[0].executed and self._timeline[0].t_end < now - HISTORY_S:
            self._timeline.popleft()

    def truncated(self, kept_seq: int, now: float) -> None:
        """The board discarded what was queued after ``kept_seq``: drive the re-plan from there."""
        pending, self._pending = self._pending, None
        self._timeline = deque(e for e in self._timeline if e.seq is None or not _seq_after(e.seq, kept_seq))
        if pending is None:
            return
        self.stats.truncations += 1
        expected_kept = seq_add(pending.from_seq, -1)
        if kept_seq != expected_kept and self.last_estimate_um is not None:
            # The board had begun more than the re-plan assumed: plan again from the end of what it kept, once
            # the STATUS that follows this ACK has said where the board's schedule stands (it arrives just
            # after: an ACK wins the bus over a STATUS).
            self._legs.clear()
            self._upcoming.clear()
            self._kept_more = pending.measured_at if pending.measured_at is not None else now
            return
        self._legs = deque(pending.legs)
        self._upcoming.clear()

    def paused(self, now: float) -> None:
        self._paused_at = now

    def resumed(self, now: float) -> None:
        if self._paused_at is not None:
            pause = now - self._paused_at
            for entry in self._timeline:
                if not entry.executed and entry.t_end > self._paused_at:
                    entry.t_start += pause if entry.t_start > self._paused_at else 0.0
                    entry.t_end += pause
            self._paused_at = None
        self._holding = False
        self._resumed = True  # the robot may have been moved or bumped while it stood: re-plan from where it is

    @property
    def finished(self) -> bool:
        """At the goal (or as near as the approaches got): nothing more will be sent."""
        return self._finished

    @property
    def running(self) -> bool:
        return self._started_at is not None and not self._finished and self._paused_at is None

    def legs_executed(self) -> int:
        return self._legs_executed

    # --- measurements --------------------------------------------------------------------------------

    @property
    def curve_fraction(self) -> float | None:
        """How far along the curve the robot's last measured foot point lies (0 to 1): a closed loop's progress,
        which its count of segments cannot tell (it makes them as it goes)."""
        if self._foot_q is None:
            return None
        total = float(self.replanner.arc[-1])
        return min(1.0, self.replanner.arc_um(self._foot_q) / total) if total > 0 else None

    def measured(self, t_exposure: float, x_um: float, y_um: float, now: float) -> Decision:
        """A measurement of the robot (exposed at ``t_exposure``): what to do about it."""
        if self._finished or self._started_at is None:
            return None
        s = self.settings
        foot = self.replanner.foot((x_um, y_um), self._foot_q)
        self.deviation_um = foot.distance_um
        self.worst_deviation_um = max(self.worst_deviation_um or 0.0, foot.distance_um)
        if foot.distance_um > s.hard_limit_um and not self._holding:
            self._holding = True
            reason = (f"the robot is {foot.distance_um:.3g} µm from the curve at ({x_um:.2f}, {y_um:.2f}) µm, "
                      f"beyond the hard limit of {s.hard_limit_um:g} µm")  # fmt: skip
            return HoldJob(reason, {"at": now, "position_um": [x_um, y_um], "distance_um": foot.distance_um})
        self._foot_q = foot.q
        stalled = self._stalled(foot.q, now)
        if stalled is not None:
            return stalled
        self._learn(t_exposure, x_um, y_um)
        # where the robot is now: the measurement moved on by what the board executed since its exposure
        here = self._predict((x_um, y_um), t_exposure, now, now, sent_only=True)
        self.last_estimate_um, self._estimated_at = here, now
        if self._pending is not None or self._holding or self._paused_at is not None or self._kept_more is not None:
            return None
        if self._resumed:
            self._resumed = False
            return self._replan(now, self._at_cut(here, now), "resumed", t_exposure)
        if now - self._last_replan < s.min_replan_interval_s:
            return None
        current = self._current(now)
        if current is None:
            return self._check_goal(here, now)
        leg_end = self._leg_end(current)
        predicted = self._predict(here, now, leg_end.t_end, now)
        off = math.dist(predicted, leg_end.leg.end_um)
        if off > s.threshold_um:
            return self._replan(now, self._at_cut(here, now), "deviation", t_exposure, off)
        following = self._first_of_next_leg(leg_end)
        # the last measurement before the next leg's first segment can no longer be replaced
        if (
            following is not None
            and current.spec.leg not in self._switch_planned
            and following.t_start - now <= s.lead_s + s.measurement_period_s
        ):
            self._switch_planned.add(current.spec.leg)
            if following.t_start - now >= s.lead_s or following.seq is None:
                return self._replan(now, self._at_cut(here, now), "switching point", t_exposure, off)
        return None

    # --- internals -----------------------------------------------------------------------------------

    def _stalled(self, q: float, now: float) -> HoldJob | None:
        """A hold when the robot has not got on along the curve for ``stall_s``: the re-plans are not leading
        it anywhere (the method cannot lead these sectors on from here), and a person must look."""
        arc = self.replanner.arc_um(q)
        if self._progress_at is None or arc > self._best_arc + self.settings.epsilon_um:
            self._best_arc, self._progress_at, self._replans_then = max(arc, self._best_arc), now, self.stats.replans
            return None
        if now - self._progress_at < self.settings.stall_s or self._paused_at is not None or self._holding:
            return None
        self._holding = True
        self._progress_at = None  # after a resume, it has stall_s again
        where = self.replanner.curve.user_parameter(q)
        reason = (
            f"no progress along the curve for {self.settings.stall_s:g} s ({self.stats.replans - self._replans_then} "
            f"re-plans meanwhile) near {where}: the method cannot lead the robot's sectors on from there as they "
            f"move ({', '.join(f'{d:.1f}°' for d in self.velocities.directions_deg())}); check its calibration"
        )
        return HoldJob(reason, {"at": now, "stalled_at": where})

    def _learn(self, t: float, x: float, y: float) -> None:
        """The displacement between this measurement and the last, if the robot spent it on one sector."""
        last, self._last_measured = self._last_measured, (t, x, y)
        if last is None or not 0 < t - last[0] <= 3 * self.settings.measurement_period_s:
            return
        by_sector: dict[int, float] = {}
        for entry in self._timeline:
            if math.isnan(entry.t_start) or entry.t_end <= last[0] or entry.t_start >= t:
                continue
            overlap = min(entry.t_end, t) - max(entry.t_start, last[0])
            by_sector[entry.spec.sector] = by_sector.get(entry.spec.sector, 0.0) + overlap
        if len(by_sector) != 1:
            return
        ((sector, moving_s),) = by_sector.items()
        if moving_s < 0.95 * (t - last[0]):
            return  # the board idled part of it (or the model is unsure when): not one sector's motion alone
        self.velocities.observe(sector, ((x - last[1]) / moving_s, (y - last[2]) / moving_s))

    def _plan_legs(self, start_um: tuple[float, float], keep_sector: int = 0) -> list[PlannedLeg]:
        # the legs go where the sectors were measured to go; the sign rules stay the calibration's
        self.replanner.set_directions(self.velocities.directions_deg(), rules_deg=self.calibration.directions_deg)
        replan = self.replanner.plan_from(start_um, self._foot_q, self.settings.legs_ahead, keep_sector=keep_sector)
        self._foot_q = replan.foot.q
        self._reached = replan.reached
        legs = list(replan.legs)
        if replan.reached:
            end = legs[-1].end_um if legs else start_um
            legs += self.replanner.approach(end, self.settings.epsilon_um - self.settings.threshold_um, self._foot_q)
        self._legs = deque(legs)
        self._upcoming.clear()
        return legs

    def _replan(
        self,
        now: float,
        cut: tuple[tuple[float, float], int | None],
        reason: str,
        measured_at: float | None,
        off_um: float = 0.0,
    ) -> Decision:
        start_um, from_seq = cut
        replaced = len({e.spec.leg for e in self._upcoming} | {e.spec.leg for e in self._after(from_seq)})
        replaced += len(self._legs)
        saved = (self._legs, self._upcoming, self._reached, self._foot_q)
        # a deviation in the middle of a leg shifts the leg: the sector driven at the cut is kept to the boundary
        keep = self._sector_at_cut(from_seq) if reason == "deviation" else 0
        try:
            legs = self._plan_legs(start_um, keep)
        except PiezodError as err:
            self._legs, self._upcoming, self._reached, self._foot_q = saved
            self._holding = True
            return HoldJob(f"no re-plan from ({start_um[0]:.2f}, {start_um[1]:.2f}) µm: {err}",
                           {"at": now, "position_um": list(start_um)})  # fmt: skip
        self._last_replan = self._decided_at = now
        self.stats.replans += 1
        self.stats.by_reason[reason] = self.stats.by_reason.get(reason, 0) + 1
        event: dict[str, object] = {
            "at": now, "from_um": [start_um[0], start_um[1]], "reason": reason, "legs_replaced": replaced,
            "legs_new": len(legs), "from_seq": from_seq, "deviation_um": off_um, "measured_at": measured_at,
        }  # fmt: skip
        self._record(event)
        if from_seq is not None and self.truncate:
            self._pending = _Pending(from_seq, list(self._legs), measured_at)
            self._legs.clear()
        return Replace(from_seq if self.truncate else None, event)

    def _record(self, event: dict[str, object]) -> None:
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def _sector_at_cut(self, from_seq: int | None) -> int:
        """The sector of the last segment before the cut (the one the robot will be driving there)."""
        before = [e for e in self._timeline if e.seq is not None and (from_seq is None or _seq_after(from_seq, e.seq))]
        return before[-1].spec.sector if before else 0

    def _after(self, from_seq: int | None) -> list[_Entry]:
        if from_seq is None:
            return []
        return [e for e in self._timeline if e.seq is not None and not _seq_after(from_seq, e.seq)]

    def _make_next_leg(self) -> bool:
        """Segments for the next planned leg; plan further (as commanded) when the horizon runs out."""
        if not self._legs:
            if self._reached:
                return False
            end = self._timeline[-1].leg.end_um if self._timeline else None
            if end is None:
                return False
            try:
                self._plan_legs(end)
            except PiezodError:
                return False
            if not self._legs:
                return False
        leg = self._legs.popleft()
        number = self._next_leg
        self._next_leg += 1
        c = self.calibration
        velocity = self.velocities.velocity(leg.sector)
        speed = math.hypot(*velocity)
        total_us = round(leg.length_um / speed * 1e6)
        if total_us < 1:
            return self._make_next_leg() if self._legs or not self._reached else False
        for duration in split_duration_us(total_us, self.settings.segment_us):
            spec = SegmentSpec(leg.sector, c.amplitude_v, c.frequency_hz, duration, number)
            self._upcoming.append(_Entry(spec, leg))
        return True

    def _queued_ahead_s(self, now: float) -> float:
        """Excitation sent and not yet executed, by the model (all of it, before START)."""
        if self._started_at is None:
            return sum(entry.duration_s for entry in self._timeline)
        ahead = 0.0
        for entry in self._timeline:
            if not entry.executed and entry.t_end > now:
                ahead += entry.t_end - max(entry.t_start, now)
        return ahead

    def _current(self, now: float) -> _Entry | None:
        """The segment running now (by the model), or the next to run; None when nothing is left."""
        for entry in self._timeline:
            if not entry.executed and entry.t_end > now:
                return entry
        return self._upcoming[0] if self._upcoming else None

    def _leg_end(self, entry: _Entry) -> _Entry:
        """The last segment of ``entry``'s leg that is sent or made (with its modelled end)."""
        last = entry
        for other in (*self._timeline, *self._upcoming):
            if other.spec.leg == entry.spec.leg:
                last = other
        return last

    def _first_of_next_leg(self, leg_end: _Entry) -> _Entry | None:
        for other in (*self._timeline, *self._upcoming):
            if other.spec.leg > leg_end.spec.leg:
                return other
        return None

    def _model_unsent(self, now: float) -> None:
        """When the segments not yet sent would run: after those sent, and not before they can reach the board."""
        t = max(self._timeline[-1].t_end + self._dead_s if self._timeline else now, now + self.settings.one_way_s)
        for entry in self._upcoming:
            entry.t_start, entry.t_end = t, t + entry.duration_s
            t = entry.t_end + self._dead_s

    def _predict(
        self, at_um: tuple[float, float], t0: float, t1: float, now: float, *, sent_only: bool = False
    ) -> tuple[float, float]:
        """``at_um`` at ``t0`` moved on by the commanded motion until ``t1`` (the model's timing), the segments
        not yet sent included unless ``sent_only``."""
        x, y = at_um
        if not t1 > t0:
            return x, y
        self._model_unsent(now)
        for entry in (*self._timeline, *(() if sent_only else self._upcoming)):
            if math.isnan(entry.t_start) or entry.t_end <= t0:
                continue
            if entry.t_start >= t1:
                break
            overlap = min(entry.t_end, t1) - max(entry.t_start, t0)
            if overlap > 0:
                vx, vy = self.velocities.velocity(entry.spec.sector)
                x += vx * overlap
                y += vy * overlap
        return x, y

    def _at_cut(self, here: tuple[float, float], now: float) -> tuple[tuple[float, float], int | None]:
        """Where a re-plan starts: the first segment that begins at least ``lead_s`` from now (sent or not)."""
        for entry in self._timeline if self.truncate else ():  # an older board's queue is never cut
            if not entry.executed and entry.t_start >= now + self.settings.lead_s:
                return self._predict(here, now, entry.t_start, now), entry.seq
        last_end = self._timeline[-1].t_end if self._timeline else now
        return self._predict(here, now, max(last_end, now + self.settings.one_way_s), now), None

    def _end_of_timeline(self, now: float) -> tuple[tuple[float, float], int | None]:
        here = self.last_estimate_um or (math.nan, math.nan)
        last_end = self._timeline[-1].t_end if self._timeline else now
        return self._predict(here, self._estimated_at, max(last_end, now), now, sent_only=True), None

    def _check_goal(self, here: tuple[float, float], now: float) -> Decision:
        """Everything sent has run: at the goal, or one more approach to it."""
        if not self._reached or self._legs or self._upcoming:
            return None
        if self._timeline and not all(e.executed for e in self._timeline):
            return None
        error = math.dist(here, self.replanner.goal_um)
        if error <= self.settings.goal_tolerance_um or self.stats.goal_approaches >= MAX_GOAL_APPROACHES:
            self._finished = True
            return None
        self.stats.goal_approaches += 1
        legs = self.replanner.approach(here, self.settings.epsilon_um - self.settings.threshold_um, self._foot_q)
        if not legs:
            self._finished = True
            return None
        self._legs = deque(legs)
        self._last_replan = self._decided_at = now
        self.stats.replans += 1
        self.stats.by_reason["goal"] = self.stats.by_reason.get("goal", 0) + 1
        event: dict[str, object] = {"at": now, "from_um": [here[0], here[1]], "reason": "goal", "legs_replaced": 0,
                                    "legs_new": len(legs), "from_seq": None, "deviation_um": error}  # fmt: skip
        self._record(event)
        return Replace(None, event)

    def _shift_all(self, by_s: float) -> None:
        for entry in self._timeline:
            entry.t_start += by_s
            entry.t_end += by_s


def _seq_after(a: int, b: int) -> bool:
    """Whether sequence number ``a`` comes after ``b`` (the protocol's serial arithmetic)."""
    return seq_diff(a, b) > 0
