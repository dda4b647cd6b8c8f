"""``station doctor``: one recording and its config inspected before a lab records a whole set.

Everything that would make a session unmeasurable, or measurable with a hidden mistake, said
in plain words: the container's timestamps and frames lost, exposure and focus that moved, the
floor markers and the survey, the lens's millimetres, the robot marker's size against the
config, and what the analysis finds (runs, and why motions are not runs). Nothing is stored.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from station.app.analyze import Progress, analyze_fleet
from station.app.results import VideoAnalysis
from station.app.selfcal import LensSource
from station.core.camera import Intrinsics
from station.errors import StationError
from station.io.config import StationConfig
from station.io.surveyfile import SavedSurvey
from station.io.video import VideoReader, probe, read_ahead
from station.vision.detect import family_of, markers_in_view
from station.vision.refine import KERNEL
from station.vision.steadiness import ImageSteps, image_steps, look


class Level(enum.Enum):
    """How much a finding matters: fine, worth a look, or the session cannot be measured as is."""

    OK = "ok"
    CHECK = "check"
    PROBLEM = "problem"


@dataclass(frozen=True)
class Finding:
    topic: str
    level: Level
    text: str


@dataclass
class Diagnosis:
    """What ``station doctor`` found in one recording."""

    video: Path
    findings: list[Finding] = field(default_factory=list)

    def add(self, topic: str, level: Level, text: str) -> None:
        self.findings.append(Finding(topic, level, text))

    @property
    def worst(self) -> Level:
        order = [Level.OK, Level.CHECK, Level.PROBLEM]
        return max((f.level for f in self.findings), key=order.index, default=Level.OK)

    def as_json(self) -> dict[str, Any]:
        """``station doctor --json``."""
        findings = [{"topic": f.topic, "level": f.level.value, "text": f.text} for f in self.findings]
        return {"video": str(self.video), "worst": self.worst.value, "findings": findings}


def diagnose(path: Path, cfg: StationConfig, intrinsics: Intrinsics, *, lens_source: LensSource,
             saved_survey: SavedSurvey | None = None, progress: Progress | None = None) -> Diagnosis:
    """Inspect ``path`` with its config and lens; never raises for what it finds. ``progress``:
    told the frames read, as analyze is."""
    d = Diagnosis(path)
    analyses: list[VideoAnalysis] = []
    problem: Finding | None = None
    try:
        analyses = analyze_fleet(path, cfg, intrinsics, set_name=cfg.set or "doctor", lens_source=lens_source,
                                 saved_survey=saved_survey, progress=progress)
    except StationError as err:
        problem = Finding("analysis", Level.PROBLEM, str(err))
    _video(d, path, intrinsics, analyses[0] if analyses else None)
    _speed(d)
    if problem is not None:
        d.findings.append(problem)
    configs = {m.name: m.cfg for m in cfg.fleet()}
    for a in analyses:
        own = Diagnosis(path)
        if a.refused is not None:
            own.add("lens", Level.PROBLEM, a.refused)
        _analysis(own, a, configs[a.robot])
        # With several robots in the arena each finding names its robot.
        who = f"{a.robot}: " if len(analyses) > 1 else ""
        d.findings += [replace(f, topic=f"{who}{f.topic}") for f in own.findings]
    return d


IN_VIEW_FRAMES = 6   # frames spread over a video, looked at in every dictionary family


def _in_view(path: Path, cfg: StationConfig) -> str:
    """What markers the video holds, when the robot's is seldom seen: every dictionary family's
    ids in a few frames spread over it, the floor's named, so that a wrong id or dictionary in
    [robot_marker] shows what it should be."""
    total = max(probe(path).expected_frames, 1)
    wanted = {round(i * (total - 1) / max(IN_VIEW_FRAMES - 1, 1)) for i in range(IN_VIEW_FRAMES)}
    with VideoReader(path) as reader:
        frames = [f.gray for i, f in enumerate(reader) if i in wanted]
    found = markers_in_view(frames)
    floor_family = family_of(cfg.floor.dictionary)
    floor_ids = {m.id for m in cfg.floor.markers}
    listed = []
    for family, ids in found.items():
        others = {k: n for k, n in ids.items() if not (family == floor_family and k in floor_ids)}
        if others:
            listed.append(f"{family} " + ", ".join(f"id {k} (in {n})" for k, n in others.items()))
    if not listed:
        return (f"no other marker of any dictionary is in {len(frames)} frames spread over the video: is the "
                "robot marker in view, and lit?")
    return (f"in {len(frames)} frames spread over the video, besides the floor markers: {'; '.join(listed)} "
            "(a dictionary's 50, 100 and 250 are the first ids of its 1000): is [robot_marker] id or "
            "dictionary one of these?")


def _frames(path: Path) -> tuple[list[float], ImageSteps, str | None]:
    """Every frame's time, brightness and sharpness, read for themselves: when the analysis did
    not get as far as the frames."""
    t, bright, sharp = [], [], []
    with VideoReader(path) as reader:
        for f, (b, s) in read_ahead(reader, look):
            t.append(f.t_s)
            bright.append(b)
            sharp.append(s)
    ts = np.array(t)
    return t, image_steps(ts, np.array(bright), np.array(sharp)), reader.error


def _video(d: Diagnosis, path: Path, intrinsics: Intrinsics, analysis: VideoAnalysis | None) -> None:
    """The recording itself: size and rate, timestamps, frames lost, exposure, focus and light,
    from the analysis's pass over the frames when it made one."""
    try:
        info = probe(path)
        if analysis is not None and analysis.steps is not None:
            t, steps, error = [o.t_s for o in analysis.observations], analysis.steps, analysis.decode_error
        else:
            t, steps, error = _frames(path)
    except StationError as err:
        d.add("video", Level.PROBLEM, str(err))
        return
    size_ok = (info.width_px, info.height_px) == (intrinsics.width_px, intrinsics.height_px)
    d.add("video", Level.OK if size_ok else Level.PROBLEM,
          f"{info.width_px}x{info.height_px}, {info.fps:g} frames/s, {len(t)} frames over "
          f"{(t[-1] - t[0]) if t else 0:.1f} s" + ("" if size_ok else
          f"; the camera file is for {intrinsics.width_px}x{intrinsics.height_px}: calibrate this camera"))
    if error:
        d.add("timestamps", Level.CHECK, error)
    ts = np.array(t)
    frame_s = 1.0 / info.fps if info.fps else float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
    gaps = np.diff(ts) if ts.size > 1 else np.zeros(0)
    lost = gaps[gaps > 1.5 * frame_s] if frame_s else gaps[:0]
    if lost.size:
        dropped = round(float(np.sum(lost)) / frame_s) - lost.size
        d.add("frames", Level.CHECK, f"{lost.size} gap(s) without frames, the longest {lost.max():.2f} s "
              f"(about {dropped} frames dropped by the camera or the recorder): runs across them are kept "
              "only where the drive bridges the gap")
    else:
        d.add("frames", Level.OK, "no frame missing: the timestamps step evenly")
    for name, jumps, what in (("exposure", steps.exposure_jumps_s, "brightness"),
                              ("focus", steps.focus_jumps_s, "sharpness")):
        if jumps:
            d.add(name, Level.CHECK, f"the image's {what} jumped {len(jumps)} time(s), first at "
                  f"{jumps[0]:.2f} s and last at {jumps[-1]:.2f} s: lock the camera's {name} (auto {name} "
                  "moves the marker's edges, and rests that span a jump are measured through it)")
        else:
            d.add(name, Level.OK, f"the {what} holds steady through the recording")
    bright = steps.brightness
    if bright.size and bright.max() < 60:
        d.add("light", Level.CHECK, f"a dark recording (mean grey level {bright.mean():.0f} of 255): the "
              "markers are found, but their corners are noisier; more light, or a longer exposure with "
              "the robot's speed in mind")
    elif bright.size:
        lo, hi = np.percentile(bright, (5, 95))
        d.add("light", Level.OK, f"mean grey level {lo:.0f} to {hi:.0f} of 255")


def _speed(d: Diagnosis) -> None:
    """Whether the per-frame edge refinement runs in its C kernel or in numpy (a station
    installed where no C compiler was found): the same numbers, ten times the CPU."""
    if KERNEL == "C":
        d.add("speed", Level.OK, "the marker edges are refined by the compiled kernel")
    else:
        d.add("speed", Level.CHECK, "the marker edges are refined in numpy, at about ten times the CPU of "
              "the compiled kernel (no C compiler was found when station was installed): install one "
              "(build-essential, Xcode's command-line tools or MSVC) and install station again")


def _analysis(d: Diagnosis, a: VideoAnalysis, cfg: StationConfig) -> None:
    s = a.survey
    if s.markers:
        used = [m for m in s.markers if m.used]
        level = Level.OK if s.rms_mm <= 3 * cfg.floor.position_sigma_mm else Level.CHECK
        d.add("floor markers", level, f"{len(used)} of {len(cfg.floor.markers)} surveyed markers used, "
              f"fitting to {s.rms_mm:.2f} mm RMS ({s.rms_px:.2f} px)"
              + (f"; left out: {', '.join(map(str, s.outliers))}" if s.outliers else "")
              + (f"; not seen: {', '.join(map(str, s.missing))}" if s.missing else ""))
    else:
        d.add("floor markers", Level.OK, "the saved survey's pose, checked against this video")
    lens = a.lens
    if lens is not None and math.isfinite(lens.working_sigma_mm):
        level = Level.OK if lens.working_sigma_mm <= cfg.lens.max_sigma_mm else Level.PROBLEM
        d.add("lens", level, f"expected mapping error {lens.working_sigma_mm:.2f} mm where the robot rested "
              f"(at most {cfg.lens.max_sigma_mm:g} mm, [lens] max_sigma_mm)")
    elif lens is not None:
        d.add("lens", Level.CHECK, f"its millimetres are not known: {lens.note or 'not refined'}")
    share = a.frames_with_marker / a.frames if a.frames else 0.0
    rm = cfg.robot_marker
    which = ", ".join(f"{k.id} ({k.size_mm:g} mm at {k.height_mm:g} mm)" for k in rm.markers)
    seen = (f"{'marker' if len(rm.markers) == 1 else 'target of markers'} {which}, {rm.dictionary}, seen in "
            f"{a.frames_with_marker} of {a.frames} frames ({share:.0%})")
    if share < 0.5:
        seen += "; " + _in_view(a.path, cfg)
    d.add("robot marker", Level.OK if share >= 0.5 else Level.CHECK, seen)
    for note in a.notes:
        d.add("analysis", Level.CHECK, note)
    d.add("runs", Level.OK if a.runs else Level.PROBLEM,
          f"{len(a.runs)} run(s) found" + (f"; {len(a.rejected)} motion(s) not runs:" if a.rejected else ""))
    for m in a.rejected:
        d.add("runs", Level.OK if m.reason.startswith("carry-back") else Level.CHECK,
              f"{m.t_start_s:.1f}-{m.t_stop_s:.1f} s: {m.reason}")
