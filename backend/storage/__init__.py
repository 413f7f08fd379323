"""The storage layer: every database read and write of the service, one module per concern.

Functions take a session (a write session's transaction began with BEGIN
IMMEDIATE, so each function body is serialised against every other writer) and
write functions commit before returning. The run state machine::

    queued --claim--> running --finish--> succeeded | failed | cancelled
       ^                 |  lease expired: attempts < max -> queued, else failed
       |                 |  cancel -> cancel_requested (worker stops, finishes)
       +--retry-- failed | cancelled

``runs`` (create, list, cancel, retry, delete), ``leases`` (claim, heartbeat,
expiry, restart recovery, finish), ``results`` (metric and grid rows),
``checkpoints`` (files in the data folder), ``sweeps``, ``compare`` (curves
across seeds) and ``export`` (CSV).
"""
