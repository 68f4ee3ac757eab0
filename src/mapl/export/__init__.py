"""Export of a trained policy for deployment on the robot: ONNX, TorchScript and a JSON spec."""
