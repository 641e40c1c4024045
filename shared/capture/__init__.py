"""The capture: a robot run on disk, as the edge agent records it and the backend reads it.

Both sides import it (the agent records with it, the backend reads captures, writes the
converted datasets and keeps a live stream with it), so the format has one owner:

    layout.py          names, files and their order, MCAP_MAGIC, capture_files (the listing)
    metadata.py        rosbag2's metadata.yaml (files, topics, counts; custom_data)
    recorder.py        McapRecorder: messages into a capture (config and listener in recorder_types.py;
                       disk_watch.py pauses images on a low disk, seal.py finishes a file on a full one)
    reader.py          has_summary, and every message with each chunk's CRC checked
    recover.py         rebuilds files a crash left without a footer (`edge-agent recover`)
    info.py            counts, rates, gaps and pose coverage (`edge-agent info`)

Nothing here imports edge_agent or backend.
"""
