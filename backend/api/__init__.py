"""HTTP layer: dependencies (``deps``), the router tree (``main``) and thin routes."""
