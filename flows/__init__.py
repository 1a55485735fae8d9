"""The pilotcore application: Prefect flows that sequence pilotcore functions, and the ``pilot`` CLI."""
