"""Frame sources (OpenCV capture, image folder, simulated camera) behind one interface."""
