"""Camera edge: frame sources (OpenCV capture, replayed video, the simulator's renderer)."""
