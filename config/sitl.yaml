# ArduPilot SITL: streetnavd connects to the simulator's SERIAL0 (tcp 5760; SITL waits for this
# connection before it starts), renders the synthetic city from SITL's truth (SIMSTATE) as its
# camera, and flies the seed-0 paper scenario by itself. SITL's parameters: deploy/sitl/streetnavd-sitl.parm.
# docker compose (docker-compose.yml) runs it with `--mavlink tcp:sitl:5760` (the service name
# resolves only inside the compose network); this URL is for a SITL on this machine.
mavlink:
  url: tcp:127.0.0.1:5760
  system_id: 1
  component_id: 191
  estimate: vision_position_estimate
  setpoint_rate_hz: 15
  yaw_source: auto                   # reads EK3_SRC1_YAW: 1 compass, 6 ours (start.yaw_deg needed)
  heartbeat_timeout_s: 5.0           # SITL in a busy container can stall for a moment

camera:
  source: sim
  sim_seed: 0
  fps: 20
  # The SIM_STATE camera stamps each truth with the time_boot_ms of the ATTITUDE sent with it and
  # renders the frame's own instant, so its frames are not late (the real-SITL flights of
  # 2026-12-21 rendered a truth 15 ms old, median). SITL has no vibration to measure a latency
  # from: the daemon warns (camera_latency_not_measured) and flies on this value until its
  # manoeuvres make the measurement sharp.
  latency_ms: 0
  estimate_latency: true

# Written by the compose `world` service (`streetnavd world --seed 0 --out /var/lib/streetnavd/world`).
mission: /var/lib/streetnavd/world/scenario/mission.yaml

flight:
  auto_takeoff: true                 # a simulator: GUIDED, arm and take off without a pilot
  on_complete: hover

logging:
  dir: /var/log/streetnavd
  level: info

state_dir: /var/lib/streetnavd
