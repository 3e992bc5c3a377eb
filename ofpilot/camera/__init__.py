"""Camera edge: frame sources (OpenCV capture, replayed video), calibration and the lens."""
