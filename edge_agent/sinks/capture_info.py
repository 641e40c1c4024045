"""Moved to shared/capture/info.py; kept only for benchmarks/fuzz.py, which is being edited elsewhere."""
from shared.capture.info import capture_info, format_capture_info  # noqa: F401
