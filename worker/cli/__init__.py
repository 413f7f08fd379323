"""Every ``ugarl`` command, next to the entry point (``worker.cli.main``).

Each module adds its command with ``add_parser(subparsers)`` and imports the
heavy parts (torch, the service) only inside the function that runs it.
"""
