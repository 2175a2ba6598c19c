# The paper's uniform circle as containers: a router, a recorder, the world and N robots that
# each take a free slot (--join). Explicit endpoints, multicast scouting off (zenform's default).
# docker compose or podman-compose (>= 1.6 for --scale), from the repository root:
#
#   docker compose -f docker/compose.yaml up --build --scale robot=9 --abort-on-container-exit --exit-code-from world
#   ROBOTS=50 podman-compose -f docker/compose.yaml up --scale robot=50 --abort-on-container-exit --exit-code-from world
#
# Variables: IMAGE (default zenform:latest; a registry image works the same, e.g.
# IMAGE=registry.example.org/zenform:0.1), ROBOTS (the world's robot count, default 9: scale
# `robot` to match), SCENARIO (a path inside the container, default the uniform circle),
# ROUTER_PORT (the host port the router is published on, default 7447;
# 127.0.0.1:7447 keeps it on loopback). The log lands in the `runs` volume (/data/run.mcap,
# /data/summary.json). Robots on other machines join through the published port: a robot host
# runs compose.robots.yaml with UPSTREAM=tcp/<this-host>:7447 (docs/containers.md).
name: zenform

x-zenform: &zenform
  image: ${IMAGE:-zenform:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  stop_signal: SIGTERM

services:
  router:
    <<: *zenform
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--lease-ms", "1000"]
    ports:
      - "${ROUTER_PORT:-7447}:7447"

  recorder:
    <<: *zenform
    command: ["record", "--connect", "tcp/router:7447", "--lease-ms", "1000", "-o", "/data/run.mcap"]
    volumes:
      - runs:/data
    stop_grace_period: 30s
    depends_on: [router]

  world:
    <<: *zenform
    command: ["world", "${SCENARIO:-/opt/zenform/scenarios/uniform_circle.toml}", "--robots", "${ROBOTS:-9}",
              "--connect", "tcp/router:7447", "--lease-ms", "1000", "--wait-recorder",
              "--summary-json", "/data/summary.json"]
    volumes:
      - runs:/data
    depends_on: [router, recorder]

  robot:
    <<: *zenform
    command: ["robot", "--join", "--connect", "tcp/router:7447", "--lease-ms", "1000"]
    restart: on-failure
    depends_on: [router]

volumes:
  runs: {}
