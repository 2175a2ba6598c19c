# The paper's uniform circle as containers: a router, a recorder, the world and N robots that
# each take a free slot (--join). Explicit endpoints, multicast scouting off (zenform's default).
#
#   docker compose -f docker/compose.yaml up --build --scale robot=9 --abort-on-container-exit --exit-code-from world
#   ROBOTS=50 docker compose -f docker/compose.yaml up --scale robot=50 --abort-on-container-exit --exit-code-from world
#
# The log lands in the `runs` volume (/data/run.mcap); robots on other machines can join the same
# swarm through the published port: zenform robots --count 20 --join --connect tcp/<this-host>:7447
name: zenform

x-zenform: &zenform
  image: zenform:latest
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
      - "7447:7447"

  recorder:
    <<: *zenform
    command: ["record", "--connect", "tcp/router:7447", "--lease-ms", "1000", "-o", "/data/run.mcap"]
    volumes:
      - runs:/data
    stop_grace_period: 30s
    depends_on: [router]

  world:
    <<: *zenform
    command: ["world", "/opt/zenform/scenarios/uniform_circle.toml", "--robots", "${ROBOTS:-9}",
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
