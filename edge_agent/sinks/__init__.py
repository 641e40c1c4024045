"""Where the agent's recorded messages go besides the capture (shared/capture/): the Zenoh stream
(zenoh_publisher.py) and the backfill store and server that answer for missed ranges."""
