"""The daemon's records rendered as the API's documents (``api.schemas``).

Pure conversions: a ``JobView`` or ``RobotView`` from the job manager in, a response model out.
"""

from __future__ import annotations

import time
from typing import Any

from piezod.api.schemas import (
    CalibrationOut,
    JobOut,
    LegOut,
    LinkStatsOut,
    PlanOut,
    ProgressOut,
    RobotOut,
    TimingsOut,
)
from piezod.jobs.states import JobState
from piezod.jobs.views import JobView, RobotView
from piezod.planning.plan import Plan
from piezod.planning.sectors import sector_angles_deg
from piezod.segments import Calibration


def job_out(view: JobView) -> JobOut:
    job = view.job
    p = job.progress
    sent, acked, done, leg, position = p.segments_sent, p.segments_done, p.segments_done, p.legs_done, p.position_um
    if job.state.is_finished:
        acked = p.segments_sent if job.state is JobState.COMPLETED else p.segments_done
    if view.live is not None:
        lp = view.live
        sent, acked, done, leg, position = lp.segments_sent, lp.segments_acked, lp.segments_done, lp.leg, lp.position_um
    end = view.finished_at if view.finished_at is not None else time.time()
    return JobOut(
        id=job.id,
        robot=job.robot,
        state=job.state,
        reason=job.reason,
        name=job.request.name,
        request=job.request,
        progress=ProgressOut(
            segments_total=p.segments_total,
            segments_sent=sent,
            segments_acked=acked,
            segments_done=done,
            leg=leg,
            position_um=list(position) if position is not None else None,
            planning_fraction=view.planning_fraction,
        ),
        timings=TimingsOut(
            created_at=job.created_at,
            updated_at=job.updated_at,
            started_at=view.started_at,
            finished_at=view.finished_at,
            estimated_duration_s=(job.plan_summary or {}).get("duration_s"),
            running_s=end - view.started_at if view.started_at is not None else None,
        ),
        plan=job.plan_summary,
    )


def robot_out(view: RobotView) -> RobotOut:
    robot = view.robot
    s, stats, link = robot.session, robot.session.stats, robot.port.link.stats
    info = s.info
    state = robot.board_state
    return RobotOut(
        name=robot.name,
        node_id=robot.node_id,
        link=robot.port.link.name,
        connected=robot.connected,
        problem=robot.problem,
        board_state=state.name.lower() if state is not None else None,
        faults=int(s.status.faults) if s.status is not None else None,
        queue_depth=s.status.queue_depth if s.status is not None else None,
        boot_id=s.boot_id,
        protocol=f"{info.protocol_major}.{info.protocol_minor}" if info else None,
        firmware=f"{info.firmware_major}.{info.firmware_minor}.{info.firmware_patch}" if info else None,
        acked_seq=s.acked_seq,
        done_seq=s.done_seq,
        position_um=list(robot.position_um),
        board_position_um=list(robot.board_position_um) if robot.board_position_um else None,
        busy=robot.busy,
        estopped=robot.is_estopped,
        emulated=view.emulated,
        current_job=view.current_job,
        queue=view.queue,
        queue_reason=view.queue_reason,
        next_job=view.next_job,
        calibration=calibration_out(robot.calibration),
        link_stats=LinkStatsOut(
            frames_sent=link.frames_sent,
            frames_received=link.frames_received,
            crc_errors=link.crc_errors,
            decode_errors=link.decode_errors,
            garbled=link.garbled,
            reconnects=link.reconnects,
            segments_sent=stats.segments_sent,
            retransmissions=stats.retransmissions,
            timeouts=stats.timeouts,
            nacks=stats.nacks,
            rtt_ms=stats.rtt_s * 1e3 if stats.rtt_s is not None else None,
        ),
    )


def calibration_out(c: Calibration) -> CalibrationOut:
    return CalibrationOut(
        sectors=c.sectors,
        alpha_deg=c.alpha_deg,
        sector_angles_deg=list(sector_angles_deg(c.alpha_deg, c.sectors)),
        speed_um_s=list(c.speeds),
        reference_amplitude_v=c.reference_amplitude_v,
        reference_frequency_hz=c.reference_frequency_hz,
        amplitude_v=c.amplitude_v,
        frequency_hz=c.frequency_hz,
        speed_now_um_s=[c.speed(j) for j in range(1, c.sectors + 1)],
        resonance_hz=c.resonance_hz,
        quality_factor=c.quality_factor,
        min_duration_us=c.min_duration_us,
        max_duration_us=c.max_duration_us,
        dead_time_us=c.dead_time_us,
    )


def plan_out(plan: Plan, summary: dict[str, Any], with_legs: bool) -> PlanOut:
    s = plan.settings
    return PlanOut(
        status=str(plan.status),
        reason=plan.reason,
        method=s.method,
        switching_points=plan.switching_points,
        epsilon_um=s.epsilon,
        alpha_deg=s.alpha_deg,
        sectors=s.sectors,
        length_um=plan.total_length,
        segments=summary.get("segments"),
        estimated_duration_s=summary.get("duration_s"),
        expected_end_um=summary.get("expected_end_um"),
        short_leg_count=summary.get("short_leg_count", 0),
        short_legs=summary.get("short_legs", []),
        warnings=list(plan.warnings),
        legs=[LegOut(**leg.to_dict()) for leg in plan.iter_legs()] if with_legs else None,
    )
