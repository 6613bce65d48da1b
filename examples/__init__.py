"""Examples of using the harness from outside: ONNX Runtime (run_onnx.py), a robot of your own
(custom_robot/)."""
