"""The ``ugarl`` entry point, above the server (``backend``) and the worker (``worker``).

``main.py`` composes every ``ugarl`` command: the worker's (``worker.cli``: train, worker,
sweep, bench, study, bnn) and the server's (``serve.py``: ``ugarl serve``; ``db.py``:
``ugarl db``). Nothing below imports this package, so the server never imports a worker
command and the worker never imports the server.
"""
