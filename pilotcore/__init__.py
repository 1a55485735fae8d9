"""pilotcore: pilot models for agile aircraft from a handful of demonstrations.

The library holds the physics, control, data and learning code; it imports no orchestration (Prefect lives
in the ``flows`` package), so it can be embedded elsewhere.
"""

__version__ = "0.1.0"
