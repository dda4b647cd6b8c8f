"""Images in, geometry out: marker detection and edge refinement, tracking, the lens calibration
and the floor survey. Uses cv2; reads no files (station.io does that)."""
