"""station: a vision-based ground-truth measurement station for wheeled-robot odometry.

Layers, lowest first (docs/architecture.md): :mod:`station.core` is pure maths (camera model,
runs, calibrator), :mod:`station.vision` turns images into geometry, :mod:`station.io` reads and
writes files, :mod:`station.app` holds the use cases and :mod:`station.cli` the command line.
:mod:`station.synth`, the scene renderer, is used by tests, the bench and the demo only.
"""

from __future__ import annotations

__version__ = "0.2.0"

__all__ = ["__version__"]
