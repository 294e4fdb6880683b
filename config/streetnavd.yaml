# streetnavd daemon configuration: every key with its default value.
# `streetnavd run --config FILE` reads it; `streetnavd config check FILE` validates it (field-path errors).
# Unknown keys are errors. Relative paths are relative to this file's folder.
# The systemd unit reads /etc/streetnavd/streetnavd.yaml: start from raspberry-pi.yaml for a vehicle.

mavlink:
  # pymavlink-style link to the autopilot: udpin:HOST:PORT (listen, answer the sender),
  # udpout:HOST:PORT (send to), tcpin:HOST:PORT, tcp:HOST:PORT (connect), serial:DEVICE:BAUD.
  url: udpout:127.0.0.1:14550
  system_id: 1                       # the VEHICLE's sysid: we heartbeat as this system (never 255)
  component_id: 191                  # MAV_COMP_ID_ONBOARD_COMPUTER (197 = VISUAL_INERTIAL_ODOMETRY)
  estimate: vision_position_estimate # or odometry (ArduPilot: frame 20 / child 12)
  setpoint_rate_hz: 15               # SET_POSITION_TARGET_LOCAL_NED resend rate (2..50)
  heartbeat_timeout_s: 3.0           # autopilot lost after this long without its HEARTBEAT
  yaw_source: auto                   # auto (read EK3_SRC1_YAW / EKF2_EV_CTRL) | compass | external
                                     # (external: the autopilot's heading is ours; needs start.yaw_deg)
  estimate_error_floor_m: 4.0        # the least position error the autopilot's EKF is told (posErr, m):
                                     # less lets EKF3 tilt its attitude to explain our estimate's wander
  hold_error_floor_m: null           # the same while a hold over a point goes out as a position target
                                     # (flight.hold: position); null: estimate_error_floor_m
  tilt_error_deg: 0.5                # and at least height x this x sqrt(tilt_error_correlation_s x rate):
  tilt_error_correlation_s: 10.0     # what our estimates share of the EKF's own tilt error (12 m at
                                     # 100 m, 20 Hz; docs/arducopter.md 4e); 0 turns it off
  reanchor_jump_m: 0.5               # a landmark correction larger than this goes out at once with
                                     # reset_counter raised: EKF3 resets its position instead of leaning
                                     # to explain our VO drift (needs VISO_TYPE 1; 0 blends every one)
  signing:
    key_file: null                   # MAVLink 2 signing key (32 bytes, 64 hex digits or a passphrase)
    require: false                   # reject unsigned messages (needs key_file)

camera:
  source: opencv                     # opencv | folder | sim
  device: "0"                        # opencv: index, /dev/videoN, video file, RTSP URL or GStreamer pipeline
  folder: null                       # folder: a directory of images (required with source: folder)
  fps: 20                            # frames per second to process
  calibration: null                  # camera.yaml (width, height, fx, fy, cx, cy[, dist]); required
                                     # for opencv and folder; sim uses the built-in camera model
  sim_seed: 0                        # sim: which synthetic city to render (truth from SIM_STATE/SIMSTATE)
  latency_ms: 0                      # exposure -> arrival of a frame (frames are stamped on arrival); the
                                     # starting value: with estimate_latency the daemon measures it
  estimate_latency: true             # measure the camera latency from the images (vibration against the
                                     # attitude); used once its std is under 8 ms
  rolling_shutter_ms: 0              # the sensor's readout, first row to last (row 0 first; data sheet);
                                     # VO then turns each row's points by the gyro rates. 0: global shutter

mission: null                        # mission file; null: state_dir/mission.yaml

flight:
  auto_takeoff: false                # GUIDED, arm and take off by itself (only when you mean it)
  takeoff_alt_m: null                # null: the mission altitude
  on_complete: null                  # hover | land; null: the mission's guidance.on_complete
  hold: position                     # holding over a point (a landmark's fix awaited, the hover at the end):
                                     # position (a target the autopilot's controller holds) | velocity (ours)

safety:                              # what the daemon does when things go wrong: README "Failure behaviour"
  resume_on_guided: true             # after the pilot took over (left GUIDED): fly on when GUIDED returns;
                                     # false: no more setpoints until the vehicle is disarmed (a new flight)
  camera_timeout_s: 0.5              # no camera frame for this long is a camera failure
  camera_fail_timeout_s: 5.0         # camera failed this long (holding position meanwhile): camera_fail_action
  camera_fail_action: loiter         # loiter | land | rtl (a mode change sent to the autopilot)
  camera_recover_frames: 3           # good frames in a row before the daemon navigates again
  frozen_frames: 5                   # this many repeats of one frame in a row: the camera is frozen
  frozen_mad_dn: 0.5                 # a frame repeats the previous one when their mean absolute difference
                                     # is under this many grey levels (sensor noise alone gives ~2)
  black_level_dn: 16                 # black frame: 97% of the pixels at or under this grey level
  saturated_level_dn: 250            # saturated frame: 97% of the pixels at or over this grey level

logging:
  dir: null                          # a folder per run: mavlink.tlog, track.csv (+ diagnostics), rotated;
                                     # null: no flight logs (the systemd unit's config uses /var/log/streetnavd)
  level: info                        # debug | info | warning | error (JSON lines when not on a TTY)

state_dir: null                      # where an uploaded mission lives (systemd: /var/lib/streetnavd)

control:                             # the local control socket: `streetnavd mission upload|show` (docs/control.md)
  socket: null                       # null: $RUNTIME_DIRECTORY/control.sock when systemd sets it (the unit:
                                     # /run/streetnavd/control.sock), else state_dir/control.sock, else none
  group: null                        # group let in besides the daemon's user (name or gid); null: the daemon's
                                     # own group. Mode 0660: nobody else can connect
