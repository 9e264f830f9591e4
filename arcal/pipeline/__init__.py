"""Pipeline layer: ties the model, calibration, rendering and reports together (the only layer that may)."""
