"""Pure domain maths: the camera model, marker geometry, rest and motion, runs, odometry, the
calibrator and the before/after comparison. Knows nothing of files, images, databases or printing."""
