"""What is said of a video beyond its runs: the checks that keep a measurement from passing
without a word when something is off (a floor that fits badly, a marker that looks another
size, frames left out or bridged, a lens the session moved), and the check that a survey made
earlier still holds for a video. Nothing here prints; each check returns its notes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from station.app.selfcal import Measured, SessionLens, session_changes_mm
from station.core.camera import Camera, Intrinsics
from station.core.marker import marker_on_plane
from station.core.measure import RunResult
from station.core.observation import Miss, Observation
from station.core.segment import Motion
from station.errors import InputFileError, SurveyError
from station.io.config import StationConfig
from station.io.surveyfile import SavedSurvey
from station.vision.errors import ImageMismatchError
from station.vision.survey import SurveyResult, reprojection_px, view_shift_px

# A camera moved by half a pixel moves the floor map by more than the station's accuracy, and is
# well above what the check resolves (floor-marker corners: hundredths of a px; the view: a tenth).
MOVED_PX = 0.5
# A target's markers placed on the robot with a ruler: within about half a millimetre and a tenth
# of a degree. Twice that is a layout typed or measured wrong.
LAYOUT_MM, LAYOUT_DEG = 1.0, 0.25
# A marker's side, measured with a ruler: 0.2 mm; a print at another scale is a millimetre off.
SIDE_MM = 0.6


def surveyed_before(saved: SavedSurvey, cfg: StationConfig, intrinsics: Intrinsics, path: Path,
                    floor: list[dict[int, NDArray[np.float64]]],
                    first: NDArray[np.uint8] | None) -> tuple[SurveyResult, list[str]]:
    """The saved survey as the video ``path``'s, once the video shows the camera where the survey
    saw it: the surveyed floor markers still in view (``floor``: their detections in the video's
    first frames) where the survey's pose puts them, or else the view itself (``first``: the
    video's first frame) unshifted against the survey's reference image. A camera moved by more
    than ``MOVED_PX`` (or three times the survey's own residual) is a :class:`SurveyError`; the
    notes say what could not be checked."""
    if saved.intrinsics != intrinsics:
        raise InputFileError(saved.path, f"solved with another lens (fx {saved.intrinsics.fx:.1f} px) "
                                         f"than {cfg.camera_path} gives (fx {intrinsics.fx:.1f} px): a "
                                         "pose belongs to its lens; run station survey again with this "
                                         "camera file")
    camera = Camera(intrinsics, saved.pose)
    result = SurveyResult(camera, (), (), saved.rms_mm, saved.rms_px, saved.frames)
    moved_px, seen = reprojection_px(camera, cfg.floor_corners_mm(), floor)
    how = f"{seen} surveyed floor marker(s) in view"
    if not seen:
        if saved.reference is None or first is None:
            return result, [f"no surveyed floor marker in view and no reference image beside {saved.path}: "
                            "nothing shows that the camera has not moved since the survey"]
        try:
            moved_px, how = view_shift_px(saved.reference, first), "the view against the survey's"
        except ImageMismatchError as err:
            raise InputFileError(saved.path, f"its reference image does not fit {path}: {err}") from err
    allowed_px = max(MOVED_PX, 3.0 * saved.rms_px) if math.isfinite(saved.rms_px) else MOVED_PX
    if moved_px > allowed_px:
        mm = moved_px * camera.mm_per_px(cfg.floor.z_mm)
        raise SurveyError(f"{path}: the camera has moved {moved_px:.1f} px (about {mm:.1f} mm on the floor) "
                          f"since the survey {saved.path} ({how}; at most {allowed_px:.1f} px): survey again "
                          "with this recording's view, or fix the camera where it was")
    return result, []


def silent_problems(cfg: StationConfig, m: Measured, obs: list[Observation]) -> list[str]:
    """What would otherwise pass without a word: a floor that fits much worse than it was surveyed,
    a marker that was seen but made no run and no rejected motion, and runs bridged across frames
    missing from the video."""
    notes = []
    floor_sd = cfg.floor.position_sigma_mm
    if m.survey.rms_mm > 3 * floor_sd:
        notes.append(f"the floor markers fit to {m.survey.rms_mm:.2f} mm RMS, "
                     f"{m.survey.rms_mm / floor_sd:.0f} times the survey's stated {floor_sd:g} mm ([floor] "
                     "position_sigma_mm): a marker placed or typed wrong, a lens that does not fit, or "
                     "corners blurred or too dark to find well")
    seen = sum(o.seen for o in obs)
    if seen and not m.motions:
        share = seen / len(obs)
        why = (f"the marker was seen in only {share:.0%} of the frames (too dark, blurred or small?), too "
               "few for a rest" if share < 0.5 else
               f"it never moved between two rests of {cfg.analysis.min_rest_s:g} s or more "
               "([analysis] min_rest_s)")
        notes.append(f"robot marker {cfg.robot_marker.id} seen in {seen} of {len(obs)} frames, but no run "
                     f"and no motion found: {why}")
    notes += off_plane_notes(cfg, m.survey)
    size_note = marker_size_note(cfg, m.survey, m.observations, m.motions)
    if size_note:
        notes.append(size_note)
    notes += target_notes(cfg, m.survey.camera, m.observations)
    settling = [o.t_s for o in obs if o.miss is Miss.UNSTEADY]
    if settling:
        notes.append(f"{len(settling)} frame(s) left out while the camera's exposure or focus moved "
                     f"({settling[0]:.2f} to {settling[-1]:.2f} s): its auto exposure or autofocus moves the "
                     "marker's edges; lock both on the camera")
    bridged = [mo for mo in m.motions if mo.is_run and mo.bridged_s > 0]
    if bridged:
        at = ", ".join(f"{mo.t_start_s:.1f}-{mo.t_stop_s:.1f} s ({mo.bridged_s:.2f} s)" for mo in bridged)
        notes.append(f"{len(bridged)} run(s) cross time without frames, dropped by the camera or the "
                     f"recorder: {at}; kept, as the drive on both sides of each gap agrees with where "
                     "the robot came out of it (only the rests measure a run)")
    return notes


def off_plane_notes(cfg: StationConfig, survey: SurveyResult) -> list[str]:
    """Floor markers that the measured floor heights put off the plane through the others by more
    than twice what their readings allow. The survey takes each marker at its measured height, so
    a height read wrong there moves the camera: the lab should know which markers rest on it.
    Judged one at a time against the plane through the rest, the worst first (one raised marker
    tilts a plane through all of them toward itself)."""
    f = cfg.floor
    surface = f.surface
    if surface is None:
        return []
    # A marker's height is read where it was measured (or near): its reading's sigma against the
    # plane's, not the surface's misfit between points, which such a marker itself inflates.
    allowed = 2.0 * math.sqrt(2.0) * f.heights_sigma_mm
    at = {i: c[:, :2].mean(axis=0) for i, c in f.corners_mm().items()}
    z = {i: surface.height_mm(float(x), float(y)) for i, (x, y) in at.items()}
    level = dict(at)
    off: list[tuple[int, float]] = []
    while len(level) >= 4:
        worst, dz = max(((i, _off_plane(i, level, z)) for i in level), key=lambda w: abs(w[1]))
        if abs(dz) <= allowed:
            break
        off.append((worst, dz))
        del level[worst]
    if not off:
        return []
    c = survey.camera.pose.center_mm
    above = float(c[2]) - f.z_mm
    said = ", ".join(f"{i} ({dz:+.1f} mm, which moves it "
                     f"{math.hypot(at[i][0] - c[0], at[i][1] - c[1]) * abs(dz) / above:.1f} mm in the "
                     "camera's view)" for i, dz in off)
    return [f"[[floor.heights]] put floor marker(s) {said} off the plane of the other floor markers by "
            f"more than {allowed:.1f} mm (twice what heights_sigma_mm = {f.heights_sigma_mm:g} allows): the "
            f"survey takes them at those heights; check the heights measured there, or shim the markers "
            f"level, in {cfg.path}"]


def _off_plane(i: int, at: dict[int, NDArray[np.float64]], z: dict[int, float]) -> float:
    """How far marker ``i``'s height is from the plane through the others'."""
    rest = [k for k in at if k != i]
    a = np.column_stack([np.ones(len(rest)), np.array([at[k] for k in rest])])
    coef = np.linalg.lstsq(a, np.array([z[k] for k in rest]), rcond=None)[0]
    return z[i] - float(coef @ np.array([1.0, *at[i]]))


# Edge refinement shrinks a marker symmetrically by about this much (core.bundle): part of how
# well its apparent size is measured.
APPARENT_SIZE_SIGMA = 5e-4


def marker_size_note(cfg: StationConfig, survey: SurveyResult, obs: list[Observation],
                     motions: list[Motion]) -> str | None:
    """A warning when the robot marker does not look the size ``size_mm`` and ``height_mm`` say:
    a wrong printed side, or a wrong height (which scales every position), named with the value
    of each that would fit.

    Measured over the rests' frames (all frames seen when there is no rest). The apparent size
    fixes side / (camera height - marker height) alone, so what it contradicts is the two typed
    values together: said when the mismatch, as a height, is more than twice what their stated
    uncertainties (``height_sigma_mm``, ``size_sigma_mm``) and the size's measurement allow."""
    rests = [(r.t_from_s, r.t_to_s) for mo in motions for r in (mo.start, mo.stop) if r is not None]
    seen = [o for o in obs if o.seen and math.isfinite(o.size_ratio)]
    at_rest = [o for o in seen if any(a <= o.t_s <= b for a, b in rests)]
    sample = at_rest if len(at_rest) >= 10 else seen
    if len(sample) < 10:
        return None
    ratio = float(np.median([o.size_ratio for o in sample]))
    rm = cfg.robot_marker
    distance_mm = float(survey.camera.pose.center_mm[2]) - rm.height_mm
    lift_mm = distance_mm * (1.0 - 1.0 / ratio)
    sigma_mm = math.hypot(rm.height_sigma_mm, distance_mm * rm.size_sigma_mm / rm.size_mm,
                          distance_mm * APPARENT_SIZE_SIGMA)
    if abs(lift_mm) <= 2.0 * sigma_mm:
        return None
    where = "at rest" if sample is at_rest else "in every frame it was seen (no rest found)"
    bigger = "larger" if ratio > 1 else "smaller"
    what = "the robot marker looks" if not rm.others else "the robot's markers look, on average,"
    return (f"{what} {abs(ratio - 1):.1%} {bigger} {where} than [robot_marker] size_mm = "
            f"{rm.size_mm:g} at height_mm = {rm.height_mm:g} say, as if {lift_mm:+.1f} mm off its plane: "
            f"height_mm = {rm.height_mm + lift_mm:.1f} would fit (or size_mm = {rm.size_mm * ratio:.2f}), "
            f"more than twice the {sigma_mm:.1f} mm that height_sigma_mm = {rm.height_sigma_mm:g} and "
            f"size_sigma_mm = {rm.size_sigma_mm:g} allow. Measure the top plate's height and the printed "
            f"side again (a wrong height scales every position); in {cfg.path}. Carries are judged "
            "against the marker's size at rest")


def target_notes(cfg: StationConfig, camera: Camera, obs: list[Observation]) -> list[str]:
    """For a target of several markers: a marker that no frame saw (a wrong id, or covered), one
    that looks another size than the others say it is (printed at another scale: the pose
    then leans toward it), and markers that sit apart or turned otherwise than ``[robot_marker]``
    says (a pose then jumps whenever one of them is hidden). Judged on the frames that saw every
    marker."""
    markers = cfg.robot_marker.markers
    seen = [o.corners_px for o in obs if o.seen and o.corners_px is not None]
    if len(markers) < 2 or not seen:
        return []
    quads = np.stack(seen).reshape(len(seen), -1, 4, 2)        # (F, M, 4, 2)
    visible = ~np.isnan(quads[:, :, 0, 0])
    notes = []
    for i, k in enumerate(markers):
        n = int(visible[:, i].sum())
        if n == 0:
            notes.append(f"robot marker {k.id} of the target was in none of the {len(seen)} frames that "
                         f"saw the target: check its id and that it is not covered ([robot_marker] in "
                         f"{cfg.path}); the poses came from the other markers")
    every = np.flatnonzero(visible.all(axis=1))
    if every.size < 10:
        return notes
    pick = every[np.linspace(0, every.size - 1, min(every.size, 200)).astype(int)]
    planes = [[marker_on_plane(camera, quads[f, j], k.height_mm) for j, k in enumerate(markers)]
              for f in pick]
    # The markers' sides against each other (the first's scale): the camera's height and the
    # print's scale cancel, what is left is a side typed or printed wrong.
    ratio = np.median([[m.side_mm / k.size_mm for m, k in zip(row, markers, strict=True)]
                       for row in planes], axis=0)
    sides = [(k, k.size_mm * r / ratio[0]) for k, r in zip(markers, ratio, strict=True)]
    if any(abs(s - k.size_mm) > SIDE_MM for k, s in sides):
        said = ", ".join(f"{k.id}: {s:.1f} mm (says {k.size_mm:g})" for k, s in sides)
        notes.append(f"the robot markers' sides, measured against marker {markers[0].id}'s, are {said}: one "
                     f"of them is printed at another scale or its size_mm in {cfg.path} is wrong (the pose "
                     "leans toward it); measure their printed sides")
    first = markers[0]
    for i, k in enumerate(markers[1:], start=1):
        seen_d, seen_yaw = [], []
        for row in planes:
            a, b = row[0], row[i]
            seen_d.append(math.dist(a.center_mm, b.center_mm))
            seen_yaw.append(math.remainder(b.heading_rad - a.heading_rad, math.tau))
        want_d = math.hypot(k.forward_mm - first.forward_mm, k.left_mm - first.left_mm)
        d, yaw = float(np.median(seen_d)), math.degrees(float(np.median(seen_yaw)))
        want_yaw = k.yaw_deg - first.yaw_deg
        if abs(d - want_d) > LAYOUT_MM or abs(yaw - want_yaw) > LAYOUT_DEG:
            notes.append(f"robot markers {first.id} and {k.id} are {d:.1f} mm apart and turned {yaw:+.2f} "
                         f"deg to each other, where [robot_marker] in {cfg.path} says {want_d:.1f} mm and "
                         f"{want_yaw:+.2f} deg: measure their places on the robot again (the pose jumps by "
                         "about half the difference whenever one of them is hidden)")
    return notes


def lens_notes(m: Measured) -> list[str]:
    """A warning when the session moved the lens by more than the lens's own uncertainty allows,
    and what that did to the runs."""
    lens, b = m.lens, m.lens.bundle
    if b is None:
        return []
    k, k0 = lens.camera.intrinsics, lens.start.intrinsics
    moved_pp = math.hypot(k.cx - k0.cx, k.cy - k0.cy)
    if abs(k.fx - k0.fx) <= 2 * b.std("fx") and moved_pp <= 2 * math.hypot(b.std("cx"), b.std("cy")):
        return []
    effect = session_effect(m.lens, m.runs, m.camera_file_runs)
    return [f"the session's own evidence moved the lens: fx {lens.focal_change:+.2%} "
            f"(+- {b.std('fx') / k.fx:.2%}), principal point ({k.cx - k0.cx:+.1f}, {k.cy - k0.cy:+.1f}) px"
            f"{'; ' + effect if effect else ''}; "
            f"measured with the refined lens (expected mapping error {lens.working_sigma_mm:.2f} mm where "
            "the robot rested). The camera file alone would have been off: calibrate the lens again with the "
            "board in more places"]


def over_lens_limit(cfg: StationConfig, m: Measured) -> str | None:
    """Why a video's runs are above ``[lens] max_sigma_mm`` (what the lens leaves in a run's end
    point, what the session changed, what to do about it), or None when they are within it.
    analyze refuses to store such runs; live, which reported them already, keeps them and says it."""
    if m.worst_run_sigma_mm <= cfg.lens.max_sigma_mm:
        return None
    effect = session_effect(m.lens, m.runs, m.camera_file_runs)
    return (f"the lens and the session's evidence leave {m.worst_run_sigma_mm:.2f} mm of "
            f"expected error in a run's end point ([lens] max_sigma_mm = {cfg.lens.max_sigma_mm:g} in "
            f"{cfg.path}){'; ' + effect if effect else ''}; film the board again, tilted and in the "
            "part of the image the robot drives through, survey more floor markers there, or measure "
            "the printed robot marker's side with calipers and say so ([robot_marker] "
            f"size_sigma_mm, now {cfg.robot_marker.size_sigma_mm:g} mm); to keep these runs with that "
            f"uncertainty (each run's sigma_mm carries it), raise [lens] max_sigma_mm to "
            f"{math.ceil(m.worst_run_sigma_mm * 10.0) / 10.0:g}")


def session_effect(lens: SessionLens | None, runs: Sequence[RunResult], before: Sequence[RunResult]) -> str:
    """What the session's refinement did to the ``runs``: how far the camera file's lens alone
    would have put their x_e and y_e (``before``: the runs measured with it); empty when the lens
    was not refined or without runs."""
    moved = session_changes_mm(runs, before)
    if lens is None or not lens.refined or not moved:
        return ""
    dx, dy = np.array(moved).T
    return (f"the camera file's lens alone would have put x_e {_span(dx)} mm and y_e {_span(dy)} mm from "
            f"where the session measured them ({len(moved)} run(s))")


def _span(values: NDArray[np.float64]) -> str:
    """'+1.23' for one value (or all alike to the hundredth), '+1.20 to +1.31' for a range."""
    lo, hi = float(np.min(values)), float(np.max(values))
    return f"{lo:+.2f}" if f"{lo:+.2f}" == f"{hi:+.2f}" else f"{lo:+.2f} to {hi:+.2f}"
