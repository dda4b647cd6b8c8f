"""File formats: TOML definitions and configs, camera files, videos."""
