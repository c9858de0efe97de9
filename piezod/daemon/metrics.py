"""Prometheus metrics: read from the daemon's own counters when scraped, plus request latencies.

Counters that already exist (the sessions' and links' statistics, the store's job counts)
are collected at scrape time rather than mirrored, so they can never drift from the truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from piezod.errors import StoreError
from piezod.jobs.states import JobState

if TYPE_CHECKING:
    from piezod.daemon.daemon import Daemon

LATENCY_BUCKETS_S = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)


class Metrics:
    def __init__(self, daemon: Daemon) -> None:
        self.registry = CollectorRegistry()
        self.requests = Histogram(
            "piezod_http_request_duration_seconds",
            "Time to answer an HTTP request, by route",
            ["route", "method"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.registry.register(_DaemonCollector(daemon))

    def observe_request(self, route: str, method: str, seconds: float) -> None:
        self.requests.labels(route, method).observe(seconds)

    def render(self) -> tuple[bytes, str]:
        return generate_latest(self.registry), CONTENT_TYPE_LATEST


class _DaemonCollector(Collector):
    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon

    def collect(self) -> Iterator[Metric]:
        jobs = GaugeMetricFamily("piezod_jobs", "Jobs by state", labels=["state"])
        try:
            for state in JobState:
                jobs.add_metric([str(state)], self.daemon.store.count_jobs(states=[state]))
        except StoreError:
            pass  # /healthz says why; a scrape should still show the robots
        yield jobs
        estops = CounterMetricFamily("piezod_estops", "ESTOPs requested through the daemon")
        estops.add_metric([], self.daemon.manager.estops)
        yield estops
        robot = ["robot"]
        connected = GaugeMetricFamily("piezod_robot_connected", "1 while the robot's board answers", labels=robot)
        segments = CounterMetricFamily("piezod_segments_streamed", "SEGMENT frames sent (new ones)", labels=robot)
        retransmits = CounterMetricFamily("piezod_retransmissions", "SEGMENTs sent again", labels=robot)
        errors = CounterMetricFamily("piezod_link_errors", "Link errors by kind", labels=["robot", "kind"])
        rtt = GaugeMetricFamily("piezod_segment_rtt_seconds", "Smoothed SEGMENT-to-ACK round trip", labels=robot)
        frames = CounterMetricFamily("piezod_link_frames", "Frames on the robot's link", labels=["robot", "direction"])
        for name, r in self.daemon.robots.items():
            stats, link = r.session.stats, r.port.link.stats
            connected.add_metric([name], 1.0 if r.connected else 0.0)
            segments.add_metric([name], stats.segments_sent)
            retransmits.add_metric([name], stats.retransmissions)
            for kind, value in (("crc", link.crc_errors), ("decode", link.decode_errors), ("garbled", link.garbled),
                                ("timeout", stats.timeouts), ("nack", stats.nacks),
                                ("reconnect", link.reconnects)):  # fmt: skip
                errors.add_metric([name, kind], value)
            frames.add_metric([name, "sent"], link.frames_sent)
            frames.add_metric([name, "received"], link.frames_received)
            if stats.rtt_s is not None:
                rtt.add_metric([name], stats.rtt_s)
        yield from (connected, segments, retransmits, errors, rtt, frames)
        yield from self._trackers()

    def _trackers(self) -> Iterator[Metric]:
        robot = ["robot"]
        up = GaugeMetricFamily("piezod_tracker_connected", "1 while the robot's tracker source is open", labels=robot)
        fresh = GaugeMetricFamily("piezod_tracker_current", "1 while its latest measurement is not stale", labels=robot)
        age = GaugeMetricFamily("piezod_tracker_age_seconds", "Since the latest measurement's exposure", labels=robot)
        samples = CounterMetricFamily("piezod_tracker_samples", "Measurements received", labels=robot)
        bad = CounterMetricFamily("piezod_tracker_bad_lines", "Tracker lines refused, by why", labels=["robot", "kind"])
        reconnects = CounterMetricFamily("piezod_tracker_reconnects", "Tracker connections lost", labels=robot)
        for name, tracker in self.daemon.trackers.items():
            up.add_metric([name], 1.0 if tracker.connected else 0.0)
            fresh.add_metric([name], 0.0 if tracker.stale else 1.0)
            seconds = tracker.age_s()
            if seconds is not None:
                age.add_metric([name], seconds)
            samples.add_metric([name], tracker.received)
            for kind, count in sorted(tracker.bad_lines.items()):
                bad.add_metric([name, kind], count)
            reconnects.add_metric([name], tracker.reconnects)
        yield from (up, fresh, age, samples, bad, reconnects)
