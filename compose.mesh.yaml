# The fleet over two Zenoh routers in a mesh (docs/compose.md, "Two routers"):
#   docker compose -f compose.mesh.yaml up --attach fleet
#
# Two networks stand for two sites: `site-a` and `site-b`. Each router is on both, listens with
# the router's certificate and connects to the other one (either may start first; a router
# retries a lost neighbour every second). The world, the coordinator and r1 belong to site A,
# r2, r3 and the fleet watcher to site B; every client is given both routers, its own site's
# first, so when its router dies it goes over to the other one within about a second and the map
# keeps updating (tests/compose/test_compose_mesh.py kills each router in turn). Secured like
# compose.yaml (docs/security.md): TLS with client certificates, passwords and the ACL on both
# routers; the routers know each other by the router's certificate.
# Host ports (127.0.0.1 only): BOXPUSH_ROUTER_A_PORT (default 7447), BOXPUSH_ROUTER_B_PORT (7448).
# Other settings as in compose.yaml: BOXPUSH_FLEET, BOXPUSH_SCENARIO, BOXPUSH_LOG.

x-boxpush: &boxpush
  build:
    context: .
    dockerfile: Dockerfile
  pull_policy: never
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
    BOXPUSH_CONNECT: tls/router-a:7447,tls/router-b:7447
    BOXPUSH_CREDENTIALS: /etc/boxpush/credentials
    BOXPUSH_CONNECT_TIMEOUT: "60"
    BOXPUSH_FLEET: ${BOXPUSH_FLEET:-default}
    BOXPUSH_SCENARIO: ${BOXPUSH_SCENARIO:-scenarios/default.toml}
    BOXPUSH_LOG: ${BOXPUSH_LOG:-INFO}

x-site-a: &site-a
  networks: [site-a]
  environment:
    <<: *env
    BOXPUSH_CONNECT: tls/router-a:7447,tls/router-b:7447

x-site-b: &site-b
  networks: [site-b]
  environment:
    <<: *env
    BOXPUSH_CONNECT: tls/router-b:7447,tls/router-a:7447

x-router: &router
  <<: *boxpush
  networks: [site-a, site-b]
  depends_on:
    certs:
      condition: service_completed_successfully
  healthcheck:
    test: ["CMD", "python", "-c",
           "import socket; socket.create_connection(('127.0.0.1', 7447), timeout=1).close()"]
    interval: 2s
    timeout: 3s
    retries: 30
    start_period: 1s

x-after-routers: &after-routers
  router-a:
    condition: service_healthy
  router-b:
    condition: service_healthy

services:
  certs:
    <<: *boxpush
    networks: [site-a]
    # The router's certificate also names router-a and router-b, the names the routers and
    # their clients reach them by.
    command: ["certs", "/var/lib/boxpush/credentials", "--robots", "r1,r2,r3",
              "--router-host", "router-a", "--router-host", "router-b"]
    volumes:
      - credentials:/var/lib/boxpush/credentials

  router-a:
    <<: *router
    command: ["router", "--id", "router-a", "--listen", "tls/0.0.0.0:7447",
              "--connect", "tls/router-b:7447"]
    environment:
      BOXPUSH_FLEET: ${BOXPUSH_FLEET:-default}
      BOXPUSH_LOG: ${BOXPUSH_LOG:-INFO}
      BOXPUSH_CREDENTIALS: /etc/boxpush/credentials
    ports:
      - "127.0.0.1:${BOXPUSH_ROUTER_A_PORT:-7447}:7447"

  router-b:
    <<: *router
    command: ["router", "--id", "router-b", "--listen", "tls/0.0.0.0:7447",
              "--connect", "tls/router-a:7447"]
    environment:
      BOXPUSH_FLEET: ${BOXPUSH_FLEET:-default}
      BOXPUSH_LOG: ${BOXPUSH_LOG:-INFO}
      BOXPUSH_CREDENTIALS: /etc/boxpush/credentials
    ports:
      - "127.0.0.1:${BOXPUSH_ROUTER_B_PORT:-7448}:7447"

  world:
    <<: [*site-a, *boxpush]
    command: ["world", "--scenario", "${BOXPUSH_SCENARIO:-scenarios/default.toml}",
              "--await", "coordinator/coordinator", "--await", "robot/r1",
              "--await", "robot/r2", "--await", "robot/r3"]
    depends_on: *after-routers

  coordinator:
    <<: [*site-a, *boxpush]
    command: ["coordinator", "--state-dir", "/var/lib/boxpush"]
    volumes:
      - coordinator-state:/var/lib/boxpush
      - credentials:/etc/boxpush/credentials:ro
    depends_on: *after-routers
    healthcheck:
      test: ["CMD-SHELL", "boxpush map --json > /dev/null"]
      interval: 3s
      timeout: 10s
      retries: 40
      start_period: 2s

  robot-configs:
    <<: *boxpush
    networks: [site-a]
    command: ["robot-config", "${BOXPUSH_SCENARIO:-scenarios/default.toml}",
              "--id", "r1", "--id", "r2", "--id", "r3", "-o", "/var/lib/boxpush/robots"]
    volumes:
      - robot-configs:/var/lib/boxpush/robots

  robot-r1: &robot
    <<: [*site-a, *boxpush]
    command: ["robot", "/etc/boxpush/robots/r1.toml"]
    volumes:
      - robot-configs:/etc/boxpush/robots:ro
      - credentials:/etc/boxpush/credentials:ro
    depends_on:
      <<: *after-routers
      robot-configs:
        condition: service_completed_successfully
      world:
        condition: service_started

  robot-r2:
    <<: [*site-b, *robot]
    command: ["robot", "/etc/boxpush/robots/r2.toml"]

  robot-r3:
    <<: [*site-b, *robot]
    command: ["robot", "/etc/boxpush/robots/r3.toml"]

  goals:
    <<: [*site-b, *boxpush]
    command: ["goal", "load", "${BOXPUSH_SCENARIO:-scenarios/default.toml}", "--timeout", "60"]
    depends_on:
      coordinator:
        condition: service_healthy

  fleet:
    <<: [*site-b, *boxpush]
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

networks:
  site-a:
  site-b:

volumes:
  coordinator-state:
  robot-configs:
  credentials:
