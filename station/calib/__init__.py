"""Camera calibration: the lens from a ChArUco board, the pose from the floor survey."""
