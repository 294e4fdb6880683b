# `docker compose up`: ArduPilot Copter SITL (no GPS, external navigation) and streetnavd flying the
# seed-0 paper scenario over the synthetic city, its camera rendered from SITL's truth (SIMSTATE).
# A ground station connects to tcp 127.0.0.1:5762 (SITL SERIAL1), e.g.
#   mavproxy.py --master tcp:127.0.0.1:5762      or QGroundControl: TCP link, 127.0.0.1, 5762
# Logs (tlog + track.csv per run) are in the `logs` volume:
#   docker compose cp streetnavd:/var/log/streetnavd ./out/sitl-logs && streetnavd plot ./out/sitl-logs
# More: docs/deployment.md.
name: streetnavd-sitl

services:
  sitl:
    build:
      context: deploy/sitl
      args:
        # The parameters (deploy/sitl/streetnavd-sitl.parm) were flown on V4.7.0-dev (master
        # 90700977, 2025-07-21; ../shared/data/sitl); 4.6.2 has the same names.
        ARDUPILOT_TAG: Copter-4.6.2
    image: streetnavd-sitl:copter-4.6.2
    # Home = the mission origin, heading = the mission's start.yaw_deg (-176.71 = 183.29).
    command: ["--model", "+", "--speedup", "1", "--home", "56.4690,84.9480,120,183.29", "-I0", "-w",
              "--defaults", "/opt/sitl/copter.parm,/opt/sitl/streetnavd-sitl.parm"]
    volumes:
      - ./deploy/sitl/streetnavd-sitl.parm:/opt/sitl/streetnavd-sitl.parm:ro
    ports:
      - "127.0.0.1:5762:5762"   # SERIAL1: ground station
    restart: unless-stopped

  # One-shot: the synthetic city (cached) and the paper scenario's mission + landmark templates.
  world:
    build: .
    image: streetnavd:local
    command: ["world", "--seed", "0", "--out", "/var/lib/streetnavd/world"]
    volumes:
      - state:/var/lib/streetnavd
      - cache:/var/cache/streetnavd

  streetnavd:
    build: .
    image: streetnavd:local
    depends_on:
      world:
        condition: service_completed_successfully
      sitl:
        condition: service_started
    # SERIAL0 of SITL (it waits for this connection); the service name resolves on the compose network.
    command: ["run", "--config", "/etc/streetnavd/sitl.yaml", "--mavlink", "tcp:sitl:5760"]
    volumes:
      - ./config/sitl.yaml:/etc/streetnavd/sitl.yaml:ro
      - state:/var/lib/streetnavd
      - cache:/var/cache/streetnavd
      - logs:/var/log/streetnavd
    restart: on-failure

volumes:
  state: {}
  cache: {}
  logs: {}
