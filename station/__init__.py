"""station: a vision-based ground-truth measurement station for wheeled-robot odometry.

Pure geometry lives in :mod:`station.geometry`; lens calibration and the floor survey in
:mod:`station.calib`; the scene renderer in :mod:`station.synth`; file formats in
:mod:`station.io`; the command line in :mod:`station.cli`.
"""

from __future__ import annotations

__version__ = "0.2.0"

__all__ = ["__version__"]
