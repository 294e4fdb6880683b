# Raspberry Pi companion computer wired to an ArduPilot flight controller's TELEM port
# (Pi GPIO UART /dev/serial0 at 921600 baud; on the autopilot SERIALn_PROTOCOL=2, SERIALn_BAUD=921).
# Install as /etc/streetnavd/streetnavd.yaml for the systemd unit (docs/deployment.md).
mavlink:
  url: serial:/dev/serial0:921600
  system_id: 1
  component_id: 191
  estimate: vision_position_estimate
  setpoint_rate_hz: 15
  # The key through systemd credentials (the service's transient user cannot read a root-only file;
  # docs/deployment.md): LoadCredential=mavlink.key:/etc/streetnavd/mavlink.key in a drop-in, then
  # signing: {key_file: /run/credentials/streetnavd.service/mavlink.key, require: true}

camera:
  source: opencv
  # A V4L2 camera: USB (UVC) works as it is. The Pi camera module (CSI) speaks libcamera, which
  # the pip OpenCV cannot open: run the service through libcamera's V4L2 compatibility layer (a
  # drop-in with Environment=LD_PRELOAD=/usr/lib/aarch64-linux-gnu/libcamera/v4l2-compat.so, the
  # library libcamerify preloads; docs/deployment.md). GStreamer pipelines ("libcamerasrc ! ...
  # ! appsink") need an OpenCV built with GStreamer: the pip wheel has none.
  device: /dev/video0
  fps: 20
  calibration: /etc/streetnavd/camera.yaml   # from your camera calibration (FORMATS.md section 3)

mission: /var/lib/streetnavd/mission.yaml

flight:
  auto_takeoff: false                # the pilot takes off and switches to GUIDED

safety:
  resume_on_guided: true             # fly on when the pilot switches back to GUIDED
  camera_fail_action: loiter
  camera_fail_timeout_s: 5.0

logging:
  dir: /var/log/streetnavd           # systemd LogsDirectory=
  level: info

state_dir: /var/lib/streetnavd       # systemd StateDirectory=
