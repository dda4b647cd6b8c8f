"""Files and streams: station.toml, camera and target files, videos and live streams, encoder
logs, the run log, the detection cache, TUM tracks. Values in, values out; no measuring."""
