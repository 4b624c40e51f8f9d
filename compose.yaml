# The whole boxpush fleet in containers (docs/compose.md):
#   docker compose up --attach fleet   # everything, fleet's progress shown; Ctrl-C stops it all
# (`docker compose up fleet` starts the same, but its Ctrl-C stops only the fleet service.)
#
# One image, built from ./Dockerfile for every service (no registry: nothing is pulled, no
# `image:` key). Each service runs one role; they meet at the Zenoh router `router:7447`.
# Secured (docs/security.md): the one-shot `certs` service makes the fleet's CA, one certificate,
# key and password per identity and the router's ACL into the `credentials` volume; the router
# takes TLS with client certificates only, and every service connects with its own identity.
# The router's port is published on 127.0.0.1 only; from the host (docs/compose.md):
#   docker compose cp certs:/var/lib/boxpush/credentials ./credentials
#   boxpush watch --credentials ./credentials --connect tls/127.0.0.1:7447
# Settings, from the environment or an .env file beside this file:
#   BOXPUSH_ROUTER_PORT  host port of the router (default 7447)
#   BOXPUSH_VIEW_PORT    host port of the live web page, `docker compose up view` (default 8765)
#   BOXPUSH_FLEET        fleet name, the second key chunk (default "default")
#   BOXPUSH_SCENARIO     scenario file inside the image (default scenarios/default.toml)
#   BOXPUSH_LOG          log level of every role (default INFO)

x-boxpush: &boxpush
  build:
    context: .
    dockerfile: Dockerfile
  pull_policy: never
  # docker-init is PID 1: it reaps children and passes SIGTERM on to boxpush, whose Shutdown
  # handler closes the Zenoh session; the grace period is short because that takes well under 1 s.
  init: true
  stop_signal: SIGTERM
  stop_grace_period: 5s
  restart: "no"
  # A name lookup that gets no answer (the container cut off its network) gives up after 1 s a
  # try rather than 5, so a reconnection begun during an outage finds the router within about a
  # second of the network's return (docs/compose.md, Faults).
  dns_opt: ["timeout:1"]
  volumes:
    - credentials:/etc/boxpush/credentials:ro
  environment: &env
    BOXPUSH_CONNECT: tls/router:7447
    BOXPUSH_CREDENTIALS: /etc/boxpush/credentials
    BOXPUSH_CONNECT_TIMEOUT: "60"
    BOXPUSH_FLEET: ${BOXPUSH_FLEET:-default}
    BOXPUSH_SCENARIO: ${BOXPUSH_SCENARIO:-scenarios/default.toml}
    BOXPUSH_LOG: ${BOXPUSH_LOG:-INFO}

x-after-router: &after-router
  router:
    condition: service_healthy

services:
  certs:
    <<: *boxpush
    # Makes the credentials of the fleet's identities (kept on a later `up`), then exits.
    command: ["certs", "/var/lib/boxpush/credentials", "--robots", "r1,r2,r3"]
    volumes:
      - credentials:/var/lib/boxpush/credentials

  router:
    <<: *boxpush
    command: ["router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      BOXPUSH_FLEET: ${BOXPUSH_FLEET:-default}
      BOXPUSH_LOG: ${BOXPUSH_LOG:-INFO}
      BOXPUSH_CREDENTIALS: /etc/boxpush/credentials
    depends_on:
      certs:
        condition: service_completed_successfully
    ports:
      - "127.0.0.1:${BOXPUSH_ROUTER_PORT:-7447}:7447"
    healthcheck:
      # Healthy once the router's port accepts connections.
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), timeout=1).close()"]
      interval: 2s
      timeout: 3s
      retries: 30
      start_period: 1s

  world:
    <<: *boxpush
    # The first step waits for the coordinator and the three robots (at most 60 s), so a run
    # does not depend on which container started first (docs/design.md, Time).
    command: ["world", "--scenario", "${BOXPUSH_SCENARIO:-scenarios/default.toml}",
              "--await", "coordinator/coordinator", "--await", "robot/r1",
              "--await", "robot/r2", "--await", "robot/r3"]
    depends_on: *after-router

  coordinator:
    <<: *boxpush
    command: ["coordinator", "--state-dir", "/var/lib/boxpush"]
    volumes:
      - coordinator-state:/var/lib/boxpush
      - credentials:/etc/boxpush/credentials:ro
    depends_on: *after-router
    healthcheck:
      # Healthy once the coordinator answers a query for the map.
      test: ["CMD-SHELL", "boxpush map --json > /dev/null"]
      interval: 3s
      timeout: 10s
      retries: 40
      start_period: 2s

  robot-configs:
    <<: *boxpush
    # Writes each robot's own configuration file (docs/robot.md) from the scenario into a volume,
    # then exits; a robot reads only its file and the packaged camera calibration.
    command: ["robot-config", "${BOXPUSH_SCENARIO:-scenarios/default.toml}",
              "--id", "r1", "--id", "r2", "--id", "r3", "-o", "/var/lib/boxpush/robots"]
    volumes:
      - robot-configs:/var/lib/boxpush/robots

  robot-r1: &robot
    <<: *boxpush
    command: ["robot", "/etc/boxpush/robots/r1.toml"]
    volumes:
      - robot-configs:/etc/boxpush/robots:ro
      - credentials:/etc/boxpush/credentials:ro
    depends_on:
      <<: *after-router
      robot-configs:
        condition: service_completed_successfully
      world:
        condition: service_started

  robot-r2:
    <<: *robot
    command: ["robot", "/etc/boxpush/robots/r2.toml"]

  robot-r3:
    <<: *robot
    command: ["robot", "/etc/boxpush/robots/r3.toml"]

  goals:
    <<: *boxpush
    # Puts the scenario's [[goals]] (if any) once the coordinator is up, then exits: the
    # coordinator keeps them (and resumes them after a restart, from its state volume).
    command: ["goal", "load", "${BOXPUSH_SCENARIO:-scenarios/default.toml}", "--timeout", "60"]
    depends_on:
      coordinator:
        condition: service_healthy

  fleet:
    <<: *boxpush
    # Connects to the running system and prints its progress (sim time, robots alive, boxes in
    # the map, error against the truth) every second; a report when it stops. Launches nothing.
    command: ["fleet", "--attach"]
    depends_on:
      coordinator:
        condition: service_healthy
      goals:
        condition: service_completed_successfully
      world:
        condition: service_started
      robot-r1:
        condition: service_started
      robot-r2:
        condition: service_started
      robot-r3:
        condition: service_started

  view:
    <<: *boxpush
    # Not a part of a plain `docker compose up`: started when named (`up -d view`).
    profiles: ["view"]
    # The live web page (docs/view.md), started on its own: `docker compose up -d view`, then
    # open http://127.0.0.1:8765/ on the host. It listens on every interface inside its
    # container; the port is published on 127.0.0.1 only. It reads the fleet like any client and
    # starts nothing; the scenario gives the arena and obstacles it draws.
    command: ["view", "--http", "0.0.0.0:8765",
              "--scenario", "${BOXPUSH_SCENARIO:-scenarios/default.toml}"]
    ports:
      - "127.0.0.1:${BOXPUSH_VIEW_PORT:-8765}:8765"
    depends_on: *after-router

volumes:
  coordinator-state:
  robot-configs:
  credentials:
