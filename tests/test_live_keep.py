"""`rag3dsg live` keeps the stream as a capture on disk; when that disk fills, the build goes on
from the stream and the run says the kept capture stopped (it used to ignore the refusal)."""

from __future__ import annotations

import shutil

from backend.ingest.sources import MessageSource, RawMessage
from backend.live import _Keep
from shared.capture.recorder import McapRecorder, RecorderConfig
from tests.mcap_util import CapturePlan, planned_messages


class Listed(MessageSource):
    """A test double of a stream: the messages it is given, in order."""

    description = "a listed stream"

    def __init__(self, items: list[RawMessage]) -> None:
        self.items = items

    def __iter__(self):
        return iter(self.items)


def test_a_kept_capture_that_hits_its_disk_floor_is_reported_and_the_stream_goes_on(tmp_path, caplog):
    free = shutil.disk_usage(tmp_path).free
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="kept", min_free_disk_bytes=free * 4,
                                           resume_free_disk_bytes=free * 4, hard_floor_free_disk_bytes=free * 2))
    messages = [RawMessage(i, topic.name, log_time, cdr) for i, (log_time, topic, cdr, _) in
                enumerate(planned_messages(CapturePlan(seconds=0.2)))]
    kept = _Keep(Listed(messages), recorder)
    assert list(kept) == messages  # everything still reaches the build
    recorder.close()
    assert recorder.stopped_reason and kept.written < len(messages)
    assert caplog.text.count("the build goes on from the stream") == 1  # said once, not per message
