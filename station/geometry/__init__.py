"""Pure geometry: lens model, camera pose, frames. Knows nothing of files or images."""
