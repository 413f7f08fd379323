"""The HTTP client of the ugarl API, as used by workers and scripts.

``http`` (connection, auth, retry policy), ``reporter`` (a run's records and
checkpoints), ``lease`` (heartbeats), ``claim`` (the ``ugarl worker`` loop),
``sweeps`` (submitting and following sweeps). It speaks the REST contract of
``docs/api.md`` and never imports the service (``backend``).
"""
