"""The ESTOP prober of the fault suite, in a process of its own so that the test's own threads cannot delay it.

``python -m tests.faults.prober URL KEY ROBOT EVERY_S``: ESTOP the robot, print the wall-clock time
just before the request left ("sent T"), clear its fault and resume its queue, time a GET /healthz
("healthz SECONDS STATUS"), and again every EVERY_S, until stdin closes. The test pairs each
"sent" with the time the board printed it had the ESTOP.
"""

from __future__ import annotations

import select
import sys
import time

import httpx


def main(url: str, key: str, robot: str, every_s: float) -> None:
    with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=10) as http:
        http.get("/healthz")  # the connection is open before the first ESTOP
        while not select.select([sys.stdin], [], [], every_s)[0]:
            sent = time.time()
            answer = http.post("/v1/estop", params={"robot": robot})
            print(f"sent {sent:.6f} {answer.status_code}", flush=True)
            deadline = time.monotonic() + 5
            while http.post(f"/v1/robots/{robot}/clear-fault").status_code != 200:  # once its board has it
                if time.monotonic() > deadline:
                    print("clear-fault failed", flush=True)
                    return
                time.sleep(0.01)
            http.post(f"/v1/robots/{robot}/queue/resume")
            began = time.monotonic()
            status = http.get("/healthz").status_code
            print(f"healthz {time.monotonic() - began:.6f} {status}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4]))
