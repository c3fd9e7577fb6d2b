"""Trajectory Transformer: model, discretizer, training, calibration, ONNX export, TT checkpoint conversion."""
