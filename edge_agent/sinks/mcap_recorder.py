"""Moved to shared/capture/recorder.py; kept only for benchmarks/fuzz.py, which is being edited elsewhere."""
from shared.capture.recorder import McapRecorder, RecorderConfig  # noqa: F401
