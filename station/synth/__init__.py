"""The scene renderer: videos whose ground truth is known exactly.

:mod:`scene` describes a scene, :mod:`kinematics` drives the robot, :mod:`timeline` lays out a
session (runs, rests, carry-backs), :mod:`raycast` draws frames by casting every sub-pixel
ray of an exact OpenCV lens model, :mod:`imaging` adds what a real sensor adds, and
:mod:`render` writes the video, the truth and the lab's ``station.toml``.
"""
