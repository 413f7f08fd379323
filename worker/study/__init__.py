"""Studies: a paper's experiments as data (``studies/*.toml``), their runs, statistics and report.

Torch-free: the CLI (``ugarl study``) and the service (``/api/studies``) both import it.
"""
