"""The worker's ``ugarl`` commands: train, worker, sweep, bench, study, bnn.

Each module adds its command with ``add_parser(subparsers)`` and imports the heavy parts
(torch) only inside the function that runs it. The entry point that composes them with the
server's commands is ``ugarl.main``; no module here imports the server (``backend``).
"""
