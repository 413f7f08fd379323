"""A client that plays a worker keeping its leases: what the real worker client does.

Every claim answered through the client stores the run's lease token; every later
request on ``/worker/runs/{id}/...`` carries it (``X-Ugarl-Lease``) unless the request
sets the header itself. Tests of the refusals (no lease, another lease) use a client
without it (``leases=False``).
"""

from __future__ import annotations

import re

import httpx

from worker.contract.records import LEASE_HEADER

_RUN_CALL = re.compile(r"/worker/runs/(\d+)/")


def keep_leases(client: httpx.Client) -> httpx.Client:
    """Install the hooks on ``client`` (returned for chaining)."""
    leases: dict[str, str] = {}

    def on_request(request: httpx.Request) -> None:
        m = _RUN_CALL.search(request.url.path)
        if m and LEASE_HEADER not in request.headers and m.group(1) in leases:
            request.headers[LEASE_HEADER] = leases[m.group(1)]

    def on_response(response: httpx.Response) -> None:
        if response.request.url.path.endswith("/worker/claim") and response.status_code == 200:
            response.read()
            claimed = response.json()
            if claimed.get("lease"):
                leases[str(claimed["run"]["id"])] = claimed["lease"]

    hooks = client.event_hooks
    client.event_hooks = {
        "request": [*hooks.get("request", []), on_request],
        "response": [*hooks.get("response", []), on_response],
    }
    return client
