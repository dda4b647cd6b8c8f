"""The compiled part of station: one C kernel (station/vision/_edges.c), the marker edge
refinement that runs on every frame. Everything else is in pyproject.toml.

The extension is optional: where no C compiler is found the install goes on, and the same
refinement runs in numpy (station.vision.refine says which one a process uses).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("station.vision._edges", ["station/vision/_edges.c"], optional=True)])
