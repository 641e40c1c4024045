# AgentConfig: Everything the edge agent needs for one run.
# Robot name: its chunk in the Zenoh keys (rag3dsg/<robot>/...).
robot: scout
# Colour/depth source when not simulated.
camera: realsense
# IMU source when not simulated.
imu: ch110
# LIO odometry source when not simulated (FAST-LIO2 through zenoh-bridge-ros2dds).
odometry: zenoh
# 'host' when FAST-LIO2's stamps are already on the Jetson's clock (PTP, or the LiDAR driver's host-time
# mode); 'device' to align the LiDAR clock to the host clock from receive times.
lio_time_base: device
# JPEG quality of the recorded colour images (0-100).
jpeg_quality: 90
# Simulated sensors (set --sim SCENE to use them).
sim:
  # Scene of the synthetic world (office, living_room, kitchen); set it to use simulated sensors.
  scene: null
  # Seed of the synthetic world and its sensor noise.
  seed: 7
  # Length of the simulated capture in seconds.
  seconds: 20.0
  # An existing `rag3dsg sim` directory to replay instead of rendering a new one.
  replay: null
  # Deliver samples at their simulated times (True) or as fast as the agent takes them (False).
  realtime: false
  # Decode all images before the replay starts (benchmarks: keeps PNG decoding out of the agent's cost).
  preload_images: false
  # Record the synthetic world's instance images on /sim/instance (off: only what a real robot records).
  record_ground_truth: true
  # Drive the synthetic robot live with `rag3dsg teleop` instead of replaying the scripted lap (needs scene).
  teleop: false
  # Camera rate of the live synthetic robot (--teleop), Hz: the renderer takes 65-120 ms a frame, so not 30 Hz.
  camera_rate_hz: 5.0
# The D435.
realsense:
  # Serial number of the camera to open; None takes the first RealSense found.
  serial: null
  # Colour stream width in pixels.
  color_width: 640
  # Colour stream height in pixels.
  color_height: 480
  # Colour stream rate in Hz.
  color_fps: 30
  # Colour pixel format requested from the SDK (rgb8, bgr8, rgba8 or bgra8; delivered as RGB).
  color_format: rgb8
  # Depth stream width in pixels (before alignment to colour).
  depth_width: 640
  # Depth stream height in pixels (before alignment to colour).
  depth_height: 480
  # Depth stream rate in Hz.
  depth_fps: 30
  # Set RS2_OPTION_GLOBAL_TIME_ENABLED on every sensor that supports it, so timestamps are
  # capture times on the host's wall clock (stamp_ns known); off, they are on the camera clock.
  global_time: true
  # A recording to play once instead of a live camera (.bag from older SDKs and
  # realsense-viewer, .db3 from SDK 2.59); its own stream settings apply, not the ones above.
  playback_file: null
  # Play the recording at its recorded rate (True, may drop frames when the consumer is slow,
  # like a live camera) or as fast as the consumer takes frames (False: nothing dropped).
  playback_real_time: false
  # RS2_OPTION_FRAMES_QUEUE_SIZE on each live sensor: frames the SDK buffers per stream.
  frame_queue_size: 16
  # Colour auto exposure on/off; None keeps the camera's setting.
  color_auto_exposure: null
  # Depth (IR) auto exposure on/off; None keeps the camera's setting.
  depth_auto_exposure: null
  # IR projector on/off (off degrades depth on texture-less walls); None keeps the setting.
  emitter_enabled: null
  # Longest single wait for a frameset before the reader checks its state again, ms.
  wait_timeout_ms: 1000
  # Live: with no frames for this long the pipeline is restarted (a silent disconnect), s.
  reconnect_after_s: 3.0
  # Live: pause between attempts to (re)open the camera, s.
  retry_interval_s: 1.0
  # start() raises RealSenseNotFoundError when no matching camera is present; False keeps
  # retrying in the background instead (the camera may be plugged in later).
  require_device_at_start: true
# The CH110 IMU.
ch110:
  # Serial device path: the udev symlink (recommended), /dev/serial/by-id/..., or /dev/ttyUSB0.
  port: /dev/ch110
  # Host-side baud rate; must equal the device's (set it on the CH110 as in deploy/jetson/ch110.md).
  baud: 460800
  # Longest a single read blocks waiting for bytes, seconds; bounds how fast stop() takes effect.
  read_timeout_s: 0.05
  # Wait between attempts to reopen the port after losing it, seconds.
  reconnect_interval_s: 0.5
  # An open port that delivers no byte for this long is treated as lost and reopened, seconds.
  stale_timeout_s: 2.0
  # The output rate the device is configured for, Hz (the rate check compares against it).
  expected_rate_hz: 200.0
  # Warn when the measured packet rate falls below this fraction of expected_rate_hz.
  rate_warning_fraction: 0.8
  # Window over which the packet rate is measured, seconds.
  rate_window_s: 2.0
  # m/s^2 per g of the acceleration on the wire (HiPNUC's SDK: 9.8).
  g_mps2: 9.8
  # Largest payload length the parser accepts before calling a header false, bytes.
  max_payload_size: 506
  # Lock the port (flock) so no second process reads bytes meant for the agent.
  exclusive: true
  # `edge-agent run` fails (one line, no capture) when the port is not there at the start; False
  # starts anyway and waits for the device in the background.
  require_device_at_start: true
# Where FAST-LIO2's odometry arrives on Zenoh.
lio:
  # Zenoh key of FAST-LIO2's /Odometry as zenoh-bridge-ros2dds publishes it.
  key: Odometry
  # The Zenoh session that reaches the bridge (usually the local one: peer mode on loopback).
  zenoh:
    # peer: talk directly on the LAN; client: go through a Zenoh router.
    mode: peer
    # Endpoints to connect to, e.g. ["tcp/192.168.1.10:7447"] (a router in client mode).
    connect: []
    # Endpoints to listen on, e.g. ["tcp/0.0.0.0:7447"]; empty lets Zenoh choose in peer mode.
    listen: []
    # Discover peers on the LAN by multicast (turn off on networks that block it, and in tests).
    multicast_scouting: true
    # Mutual TLS (paths to the CA, this node's certificate and key); off unless root_ca is set.
    tls:
      root_ca: ""
      certificate: ""
      private_key: ""
    # Further Zenoh settings: key path -> JSON5 value text, applied last.
    extra_json5: {}
# The SCOUT MINI chassis on CAN (off unless base.enabled).
base:
  # Drive and record the base: /chassis/odom, /chassis/battery, /chassis/diagnostics and /cmd_vel.
  enabled: false
  # python-can interface: socketcan on the Jetson (gs_usb adapter, deploy/jetson/scout_mini.md); virtual in tests and the simulation.
  interface: socketcan
  # CAN channel: the SocketCAN interface name, or the virtual bus's name.
  channel: can0
  # Bit rate for interfaces that set it when opened; SocketCAN takes it from `ip link` (deploy/jetson/scout_mini.md).
  bitrate: 500000
  # Effective track width of the skid-steer odometry, metres (calibrate it: deploy/jetson/scout_mini.md).
  track_width_m: 0.416503
  # A wheel step longer than this between two 0x311 is a counter reset (base restart), not travel, metres.
  odometry_max_step_m: 0.5
  # Seconds between /chassis/battery and /chassis/diagnostics messages (also sent when the base's state changes).
  status_period_s: 1.0
  # With no frame from the base for this long the link is reported down, seconds (the base sends every 20 ms).
  link_timeout_s: 0.5
  # While the base reports another control mode than CAN, ask for CAN mode (0x421) this often, seconds.
  enable_retry_s: 1.0
  # First wait before reopening a broken bus, seconds; it doubles on every failure up to reconnect_max_s.
  reconnect_initial_s: 0.5
  # Longest wait between attempts to reopen the bus, seconds.
  reconnect_max_s: 5.0
  # Longest a single receive blocks, seconds; bounds how fast stop() and the periodic messages happen.
  receive_timeout_s: 0.05
  # Longest a send waits for room in the transmit queue, seconds (a full queue means nobody acknowledges).
  send_timeout_s: 0.05
  # `edge-agent run` fails (one line, no capture) when the SocketCAN interface is missing or down at the start;
  # False starts anyway and keeps trying in the background.
  require_device_at_start: true
# Driving the base from `rag3dsg teleop` through the safety gate (off unless teleop.enabled; needs base.enabled).
teleop:
  # Fastest forward or backward speed passed to the base (m/s); faster commands are clamped.
  max_linear_mps: 1.0
  # Fastest turn rate passed to the base (rad/s); faster commands are clamped.
  max_angular_rps: 1.0
  # Fastest speed-up (m/s^2): 0 to 1 m/s in one second. Slowing down is never limited.
  max_linear_accel_mps2: 1.0
  # Fastest turn-rate speed-up (rad/s^2): 0 to 1 rad/s in half a second. Slowing is never limited.
  max_angular_accel_rps2: 2.0
  # No command from the operator for this long: zero velocity.
  command_timeout_s: 0.25
  # The operator's lease lapses this long after its last claim, renew or command (a crashed client frees the robot).
  lease_timeout_s: 2.0
  # How often the gate sends to the base, driven or not (the SCOUT MINI stops by itself without commands).
  rate_hz: 50.0
  # Accept an operator's commands (`rag3dsg teleop`) and drive the base through the gate.
  enabled: false
  # The Zenoh session the operator reaches (peer on the LAN, or client of a router).
  zenoh:
    # peer: talk directly on the LAN; client: go through a Zenoh router.
    mode: peer
    # Endpoints to connect to, e.g. ["tcp/192.168.1.10:7447"] (a router in client mode).
    connect: []
    # Endpoints to listen on, e.g. ["tcp/0.0.0.0:7447"]; empty lets Zenoh choose in peer mode.
    listen: []
    # Discover peers on the LAN by multicast (turn off on networks that block it, and in tests).
    multicast_scouting: true
    # Mutual TLS (paths to the CA, this node's certificate and key); off unless root_ca is set.
    tls:
      root_ca: ""
      certificate: ""
      private_key: ""
    # Further Zenoh settings: key path -> JSON5 value text, applied last.
    extra_json5: {}
# Aligning the CH110's millisecond counter to the host clock (USB-serial latency floor about 1 ms).
imu_clock:
  # Smallest delay from capture to host arrival that no sample beats, seconds (transport, processing);
  # subtracted from the envelope. Example: 0.001 for the CH110 on USB serial, 0.02 for FAST-LIO2.
  latency_floor_s: 0.001
  # Length of the sliding window (host time) whose smallest host-minus-device difference is the envelope, seconds.
  window_s: 10.0
  # Fit the device clock's rate error from the envelope over drift_window_s and correct for it.
  estimate_drift: true
  # How far back the drift fit looks, seconds (bucket minima of window_s each).
  drift_window_s: 120.0
  # Time the bucket minima must span before a drift estimate is applied, seconds.
  drift_min_span_s: 30.0
  # A fitted drift beyond this many ppm is reported as an anomaly and not applied (a quartz clock stays near 100 ppm).
  max_plausible_drift_ppm: 500.0
  # A change of the offset beyond this is a clock step, seconds; keep it above the latency's spread.
  step_threshold_s: 0.1
  # How long every sample must sit more than step_threshold_s above the envelope before a rise counts as a step, seconds.
  step_confirm_s: 1.0
  # A sample later than the envelope by more than this is a step at once (no transport delays a sample that long), seconds.
  max_latency_s: 2.0
  # How many of the latest anomaly messages are kept for the health report.
  max_messages: 20
# Aligning the LiDAR clock to the host clock when lio_time_base is 'device' (FAST-LIO2 needs about 20 ms a scan).
lio_clock:
  # Smallest delay from capture to host arrival that no sample beats, seconds (transport, processing);
  # subtracted from the envelope. Example: 0.001 for the CH110 on USB serial, 0.02 for FAST-LIO2.
  latency_floor_s: 0.02
  # Length of the sliding window (host time) whose smallest host-minus-device difference is the envelope, seconds.
  window_s: 10.0
  # Fit the device clock's rate error from the envelope over drift_window_s and correct for it.
  estimate_drift: true
  # How far back the drift fit looks, seconds (bucket minima of window_s each).
  drift_window_s: 120.0
  # Time the bucket minima must span before a drift estimate is applied, seconds.
  drift_min_span_s: 30.0
  # A fitted drift beyond this many ppm is reported as an anomaly and not applied (a quartz clock stays near 100 ppm).
  max_plausible_drift_ppm: 500.0
  # A change of the offset beyond this is a clock step, seconds; keep it above the latency's spread.
  step_threshold_s: 0.1
  # How long every sample must sit more than step_threshold_s above the envelope before a rise counts as a step, seconds.
  step_confirm_s: 1.0
  # A sample later than the envelope by more than this is a step at once (no transport delays a sample that long), seconds.
  max_latency_s: 2.0
  # How many of the latest anomaly messages are kept for the health report.
  max_messages: 20
# Colour/depth pairing (the paper's 50 ms bound).
pairing:
  # Largest |colour stamp - depth stamp| of a pair, seconds (the paper's bound is 50 ms).
  max_pair_delta_s: 0.05
  # Unpaired frames kept per stream; beyond this the oldest is dropped (and counted).
  max_buffered: 8
# Camera poses at the colour stamps: interpolation, IMU propagation, limits, extrinsics.
poses:
  # Largest spacing of the two odometry states around a frame that is interpolated, seconds (LIO at 10 Hz: 0.1).
  max_interpolation_gap_s: 0.25
  # Longest IMU propagation from the last odometry state before a frame, seconds; beyond it the frame is unposed.
  max_propagation_s: 0.5
  # How long (host time after the frame's stamp) to wait for the odometry state after a frame before deciding, seconds.
  max_wait_s: 0.5
  # Odometry and IMU kept behind the newest sample, seconds; frames older than that are unposed.
  history_s: 3.0
  # Frames waiting for odometry at most; beyond this the oldest is decided with what is there.
  max_pending: 64
  # Largest hole in the IMU stream a propagation integrates across, seconds (200 Hz: 0.005).
  max_imu_gap_s: 0.02
  # Velocity at the start of a propagation: "twist" (the odometry's body-frame twist), "finite_difference"
  # (from the two states before the gap; stock FAST-LIO2 leaves the twist at zero), or "auto" (the twist
  # unless it is all zero).
  velocity_source: auto
  # Magnitude of gravity, m/s^2.
  gravity_mps2: 9.80665
  # Take gravity's direction in the odom frame from the accelerometer while the odometry shows the robot at rest
  # (camera_init is the IMU at start-up, not necessarily level); otherwise -z of the map frame.
  estimate_gravity_at_rest: true
  # Time at rest the gravity estimate averages over, seconds.
  rest_duration_s: 0.5
  # Largest speed between two odometry states that counts as rest, m/s.
  rest_speed_mps: 0.005
  # Largest rotation rate between two odometry states that counts as rest, rad/s.
  rest_rate_radps: 0.005
  # map -> odom (FAST-LIO2's camera_init); identity until a map alignment is known.
  map_to_odom:
    # Child origin in the parent frame, metres.
    xyz: [0.0, 0.0, 0.0]
    # Roll, pitch, yaw of the child in the parent frame, degrees (applied as yaw, then pitch, then roll).
    rpy_deg: [0.0, 0.0, 0.0]
  # The robot's sensor mounts; T_body_camera = extrinsics.T_imu_camera().
  extrinsics:
    # base_link -> camera body frame (x forward, y left, z up) of the colour camera.
    base_to_camera_link:
      # Child origin in the parent frame, metres.
      xyz: [0.12, 0.0, 1.05]
      # Roll, pitch, yaw of the child in the parent frame, degrees (applied as yaw, then pitch, then roll).
      rpy_deg: [0.0, 10.0, 0.0]
    # base_link -> imu_link (CH110).
    base_to_imu:
      # Child origin in the parent frame, metres.
      xyz: [-0.05, 0.02, 0.18]
      # Roll, pitch, yaw of the child in the parent frame, degrees (applied as yaw, then pitch, then roll).
      rpy_deg: [0.0, 0.0, 0.0]
    # base_link -> lidar_link (MID-360).
    base_to_lidar:
      # Child origin in the parent frame, metres.
      xyz: [0.05, 0.0, 0.55]
      # Roll, pitch, yaw of the child in the parent frame, degrees (applied as yaw, then pitch, then roll).
      rpy_deg: [0.0, 0.0, 0.0]
# The MCAP capture on disk.
recorder:
  # Folder that receives the capture directory (created if missing).
  output_dir: /data/captures
  # Name of the capture directory and stem of its files; "" = 'capture_<UTC time>' when opened.
  capture_name: ''
  # Uncompressed bytes collected before a chunk is closed (a SIGKILL loses at most one chunk).
  chunk_size_bytes: 4194304
  # Chunk compression: 'none', 'lz4' or 'zstd' (see the class docstring for the measurement).
  compression: none
  # Start the next file once the current one holds this many bytes; 0 = never split by size.
  split_size_bytes: 2147483648
  # Start the next file once the current one spans this many seconds of log time; 0 = never.
  split_duration_s: 0.0
  # Close the open chunk and fsync at least this often (seconds): the most a power cut loses.
  fsync_interval_s: 1.0
  # Low-water mark of free disk: below it droppable topics (images) are skipped, the rest kept.
  min_free_disk_bytes: 1073741824
  # Free disk above which images are recorded again after a low-disk pause (hysteresis).
  resume_free_disk_bytes: 2147483648
  # Free disk below which recording stops (file finished with its footer, metadata.yaml written):
  # below min_free_disk_bytes unless that is 0, and above what one disk_check_interval_s of writing takes.
  hard_floor_free_disk_bytes: 268435456
  # How often free disk space is measured (seconds).
  disk_check_interval_s: 1.0
# Queue sizes.
queues:
  # Colour and depth frames waiting to be written (2 s at 30 Hz each); beyond it the oldest is dropped and counted.
  image_capacity: 60
# Health reporting.
health:
  # Seconds between reports.
  interval_s: 1.0
  # Also print a one-line summary per report.
  console: true
  # A stream silent for this long is reported as an error.
  stale_after_s: 2.0
# Live streaming over Zenoh with backfill (off unless stream.enabled).
stream:
  # Publish every recorded message on Zenoh and answer backfill queries while recording.
  enabled: false
  # How to reach the backend: peer on the LAN, or client of a router (TLS settings go in extra_json5).
  zenoh:
    # peer: talk directly on the LAN; client: go through a Zenoh router.
    mode: peer
    # Endpoints to connect to, e.g. ["tcp/192.168.1.10:7447"] (a router in client mode).
    connect: []
    # Endpoints to listen on, e.g. ["tcp/0.0.0.0:7447"]; empty lets Zenoh choose in peer mode.
    listen: []
    # Discover peers on the LAN by multicast (turn off on networks that block it, and in tests).
    multicast_scouting: true
    # Mutual TLS (paths to the CA, this node's certificate and key); off unless root_ca is set.
    tls:
      root_ca: ""
      certificate: ""
      private_key: ""
    # Further Zenoh settings: key path -> JSON5 value text, applied last.
    extra_json5: {}
  # Zenoh priority of droppable topics (images): below reliable_priority so poses and IMU go first.
  image_priority: data_low
  # Zenoh priority of reliable topics (IMU, odometry, poses, TF, camera info, health).
  reliable_priority: data
  # Image bytes waiting for the network beyond which new images skip the stream (counted; backfill has them).
  max_queued_image_bytes: 67108864
  # Reliable messages waiting for the network beyond which they skip the stream too (counted; backfill has them).
  max_queued_reliable_messages: 100000
  # When the recording closes, wait at most this long (seconds) for the queue to go out before the end is announced.
  drain_timeout_s: 5.0
  # Seconds between attempts to open the Zenoh session while it cannot be opened (client mode, router down).
  connect_retry_s: 2.0
  # What the agent keeps in memory for backfill and how long it keeps serving after the recording.
  backfill:
    # Recent messages kept in memory besides the unflushed ones (bytes of CDR); older ones are read from disk.
    memory_tail_bytes: 67108864
    # After the recording closes, keep answering backfill this long (seconds, from the close; queries do not extend it).
    linger_s: 5.0
    # Most messages one backfill query is answered with; the reply then ends with an error reply saying where to ask again.
    max_query_messages: 2000
    # Most CDR bytes one backfill query is answered with (at least one message is always sent).
    max_query_bytes: 67108864
    # Backfill queries waiting to be answered; beyond it the widest waiting range gets a 'busy' error reply. Narrow ranges go first.
    max_pending_queries: 4
    # Nice increment of the thread that answers backfill (Linux), so recording and live streaming get the CPU first.
    worker_niceness: 10
  # The robot's stream key: every message and the end are signed with it; the backend's --source.key-file must be the same file.
  # Make it once: python -c "import secrets; print(secrets.token_hex(32))" > /etc/rag3dsg/stream.key; chmod 600 it.
  key_file: /etc/rag3dsg/stream.key
