"""What each of the lab's own inputs leaves in a run's end point: the lens and the survey, the
typed marker height, the floor (core.floor). The share every run of a video has in common,
which no number of runs averages away and which F_lon inherits whole."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from station.app.results import VideoAnalysis
from station.app.steps import survey_scale
from station.io.config import StationConfig


@dataclass(frozen=True)
class InputBudget:
    """1-sigma shares of a run's end point (mm, the median over a video's runs), and how the
    floor was described. ``lens_mm``: the session's lens with the survey it weighed, NaN when the
    lens was not refined; ``survey_mm`` then the taped survey's scale alone (NaN otherwise)."""

    lens_mm: float
    survey_mm: float
    height_mm: float
    floor_mm: float
    height_sigma_mm: float
    floor_said: str          # "flatness 3 mm, 4 mm/m", "18 measured heights"
    floor_assumed: bool      # nothing was said of the floor: an ordinary lab floor's is taken
    length_mm: float         # the runs' median length

    @property
    def shares(self) -> dict[str, float]:
        named = {"lens and survey": self.lens_mm, "survey": self.survey_mm, "marker height": self.height_mm,
                 "floor": self.floor_mm}
        return {k: v for k, v in named.items() if math.isfinite(v)}

    @property
    def total_mm(self) -> float:
        return math.hypot(*self.shares.values())

    @property
    def largest(self) -> str:
        return max(self.shares, key=lambda k: self.shares[k])

    def without_mm(self, name: str) -> float:
        """The total had one input been exact."""
        return math.hypot(*(v for k, v in self.shares.items() if k != name))


def input_budget(cfg: StationConfig, a: VideoAnalysis) -> InputBudget | None:
    """The budget of ``a``'s runs, measured with ``cfg`` (its robot's target); None without runs."""
    if not a.runs:
        return None
    member = next((m.cfg for m in cfg.fleet() if m.name == a.robot), cfg)
    rm, f = member.robot_marker, cfg.floor
    model = f.model(rm.height_sigma_mm)
    centre = a.survey.camera.pose.center_mm
    k = model.scale_sigma(float(centre[2]), rm.height_mm)
    length = float(np.median([math.hypot(r.x_s_mm, r.y_s_mm) for r in a.runs]))
    # Along each run: the floor's share of x_e, which F_lon inherits.
    floor = [model.between(r.start, r.stop, centre, rm.height_mm).in_frame(r.start.heading_rad)[0]
             for r in a.runs]
    lens = math.nan
    if a.lens is not None and a.lens.refined:
        lens = a.lens.budget_mm([(r.start, r.stop) for r in a.runs], rm.height_mm).get("now", math.nan)
    survey = math.nan if math.isfinite(lens) else length * survey_scale(cfg, a.survey)
    if f.heights:
        said = f"{len(f.heights)} measured heights, +- {model.height_sigma_of_floor_mm:.2f} mm between them"
    else:
        said = f"within {model.flatness_mm:g} mm of the markers' plane, {model.slope_mm_per_m:g} mm/m"
    return InputBudget(lens, survey, length * k, float(np.median(floor)), rm.height_sigma_mm, said,
                       f.flatness_assumed, length)
