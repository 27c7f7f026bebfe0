"""Stage-1 heatmaps over the dense goal candidates (`WORK_DIR/heatmaps/`, written by `dtnt pseudo-label`)."""
