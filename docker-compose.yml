# The cooperative demo as services, all from the project's one Dockerfile, wired by service
# names: one simulated autopilot (`sitl`) and one companion computer (`companion run`) per
# vehicle, the one-shot steps between them, and the coordinator. Files pass through the shared
# volume /demo-out (the same folder `companion demo` writes); MAVLink goes over UDP between a
# companion and its vehicle's SITL, as it goes over a serial or Ethernet link on real hardware
# (README: "docker-compose.yml and real hardware"). The companions' links are not loopback, where
# `companion run` signs MAVLink 2 by default; here they fly unsigned (`--no-signing`) so that a
# ground station on the published ports needs no key. On real hardware give the autopilot and
# the companion one key instead (`--signing-key FILE`; docs/daemon.md).
#
#   docker compose up        (needs a Docker engine; CI has none, tests/test_compose.py checks
#                             that every command below exists in the package)
#
# Not everything runs end to end yet: services marked `x-coming` name a command that is still
# being built (the test checks that it does not exist yet, and fails once it does, so that the
# mark is removed), and `x-needs` says which input comes from such a service.

x-image: &image
  build: .
  image: vineyard-companion
  volumes:
    - demo-out:/demo-out

services:
  # --- the simulated vehicles: what the autopilot board is on real hardware --------------
  # Each listens for its companion on UDP; the ports are also published on the host's
  # loopback for Mission Planner / QGroundControl / MAVProxy.
  sitl-plane:
    <<: *image
    command: ["sitl", "--vehicle", "plane", "--autopilot", "ardupilot", "--sysid", "1",
              "--terrain", "parcel-f", "--lockstep", "--connect", "udpin:0.0.0.0:14550"]
    ports: ["127.0.0.1:14550:14550/udp"]
  sitl-copter:
    <<: *image
    command: ["sitl", "--vehicle", "copter", "--autopilot", "px4", "--sysid", "2",
              "--terrain", "parcel-f", "--lockstep", "--connect", "udpin:0.0.0.0:14560"]
    ports: ["127.0.0.1:14560:14560/udp"]
  sitl-rover:
    <<: *image
    command: ["sitl", "--vehicle", "rover4ws", "--autopilot", "ardupilot", "--sysid", "3",
              "--terrain", "parcel-f", "--lockstep", "--connect", "udpin:0.0.0.0:14570"]
    ports: ["127.0.0.1:14570:14570/udp"]

  # --- phase 1: the survey ------------------------------------------------------------------
  survey:
    <<: *image
    command: ["mission-io", "survey", "/app/data/parcel_f.geojson", "--camera", "rededge",
              "--height-m", "150", "--terrain", "parcel-f",
              "--out", "/demo-out/survey.waypoints"]
  companion-plane:
    <<: *image
    command: ["companion", "run", "--vehicle", "plane", "--connect", "udpout:sitl-plane:14550",
              "--no-signing", "--mission", "/demo-out/survey.waypoints", "--terrain", "parcel-f",
              "--out", "/demo-out/plane"]
    depends_on:
      sitl-plane: {condition: service_started}
      survey: {condition: service_completed_successfully}

  # --- phase 2: the map, from what the survey's photos saw -------------------------------------
  cloud:
    <<: *image
    command: ["companion", "map", "synth", "--out", "/demo-out/map/parcel_f.laz",
              "--density", "150", "--seed", "1"]
  map:
    <<: *image
    command: ["companion", "map", "from-survey", "--tlog", "/demo-out/plane/run.tlog",
              "--cloud", "/demo-out/map/parcel_f.laz", "--terrain", "parcel-f",
              "--out", "/demo-out/map/seen", "--build"]
    depends_on:
      companion-plane: {condition: service_completed_successfully}
      cloud: {condition: service_completed_successfully}

  # --- phase 3: the rover and the quadrotor in the rows -----------------------------------------
  field-plan:
    <<: *image
    # today the rover's route through every lane; the coordinator will share the lanes
    command: ["companion", "plan", "--vehicle", "rover4ws", "--map", "/demo-out/map/seen/map",
              "--out", "/demo-out/field"]
    depends_on:
      map: {condition: service_completed_successfully}
  companion-rover:
    <<: *image
    command: ["companion", "run", "--vehicle", "rover4ws", "--connect",
              "udpout:sitl-rover:14570", "--no-signing",
              "--mission", "/demo-out/field/route.waypoints",
              "--map", "/demo-out/map/seen/map", "--terrain", "/demo-out/map/seen/map/dem.tif",
              "--out", "/demo-out/rover"]
    depends_on:
      sitl-rover: {condition: service_started}
      field-plan: {condition: service_completed_successfully}
  companion-copter:
    <<: *image
    command: ["companion", "run", "--vehicle", "copter", "--connect",
              "udpout:sitl-copter:14560", "--no-signing",
              "--mission", "/demo-out/field/copter.waypoints",
              "--terrain", "/demo-out/map/seen/map/dem.tif", "--out", "/demo-out/copter"]
    x-needs: "/demo-out/field/copter.waypoints: the quadrotor's share of the lanes, written by
      the coordinator (companion demo)"
    depends_on:
      sitl-copter: {condition: service_started}
      coordinator: {condition: service_started}

  # --- the coordinator ------------------------------------------------------------------------
  # `companion demo --phases field` in the demo's own folder layout (docs/demo.md): it reads the
  # map service's /demo-out/map/seen/map, runs the field phase (`companion field`: the lanes
  # shared between the rover and the quadrotor, their tracks checked for headland
  # co-occupancy) against the rover and quadrotor SITLs it starts in its own container (one
  # clock group), and writes /demo-out/metrics.json and report.html. A build without
  # `companion field` fails that phase in one line. `companion demo` with no --phases runs
  # the whole demo (all three phases) in this one service.
  coordinator:
    <<: *image
    command: ["companion", "demo", "--out", "/demo-out", "--phases", "field", "--seed", "1"]
    depends_on:
      map: {condition: service_completed_successfully}

volumes:
  demo-out:
