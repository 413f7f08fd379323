"""The learning core: DDPG+HER with Bayesian critics on MuJoCo Fetch tasks.

Never imports the HTTP client (``worker.client``), the CLI (``worker.cli``) or the
service (``backend``); it talks to the outside world through ``worker.core.reporting``.
"""
