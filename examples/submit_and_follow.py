"""Submit a job to a running piezod, follow it, and fetch what it did: with the Python client, in a few lines.

    .venv/bin/python examples/submit_and_follow.py            # the daemon of `./run demo`
    PIEZOD_URL=http://lab-pc:8780 PIEZOD_API_KEY=... .venv/bin/python examples/submit_and_follow.py

It writes job-N.png (curve, tube, planned legs, the path measured and estimated) and job-N-trace.csv
(what the robot's tracker measured: t,x_um,y_um,segment) beside it.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from piezod.client import JobOut, PiezodClient
from piezod.errors import ClientError

HERE = Path(__file__).parent


def show(job: JobOut) -> None:
    p = job["progress"]
    total = p["segments_total"] or "?"
    print(f"\rjob {job['id']} {job['state']:<10} {p['segments_done']}/{total} segments", end="", flush=True)


def main() -> int:
    url = os.environ.get("PIEZOD_URL", "http://127.0.0.1:8780")
    body = json.loads((HERE / "job.json").read_text(encoding="utf-8"))
    with PiezodClient(url, api_key=os.environ.get("PIEZOD_API_KEY")) as client:
        body["robot"] = client.robots()["robots"][0]["name"]  # the daemon's first robot
        try:
            job = client.submit(body)
        except ClientError as err:  # the daemon's own sentence, and the field it is about
            print(f"refused: {err} (field: {err.field})", file=sys.stderr)
            return 2
        job = client.wait(job["id"], on_update=show)
        print(f"\n{job['state']}: {job['reason']}")
        quality = job["quality"]  # the verdict on what the tracker measured (None without a tracker)
        if quality is not None:
            print(f"in the tube: {quality['in_tube']}, max deviation {quality['max_deviation_um']:.3g} µm "
                  f"over {quality['samples']} samples, {quality['end_error_um']:.3g} µm from the goal")  # fmt: skip
        Path(f"job-{job['id']}.png").write_bytes(client.plot_png(job["id"]))
        trace = client.trace(job["id"])  # "tracker"/"board": measured; "estimate": dead reckoning
        Path(f"job-{job['id']}-trace.csv").write_text(client.trace_csv(job["id"]), encoding="utf-8")
        print(f"wrote job-{job['id']}.png and job-{job['id']}-trace.csv ({len(trace['samples'])} samples, "
              f"source: {trace['source']})")  # fmt: skip
    return 0 if job["state"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
