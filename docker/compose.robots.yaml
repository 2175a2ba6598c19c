# A robot host: its own router, linked to the world host's router, and robots that join the
# world there (--join takes whichever slots are free). The world host runs compose.yaml.
# The image is the slim one (no matplotlib: a robot host never plots; docs/containers.md).
#
#   UPSTREAM=tcp/10.0.0.1:7447 docker compose -f docker/compose.robots.yaml up --build --scale robot=4
#
# Variables: UPSTREAM (required: the world host's router, as `zenform router --connect` takes it),
# IMAGE (default zenform-robot:latest, built with EXTRAS= ; any zenform image works).
name: zenform-robots

x-zenform: &zenform
  image: ${IMAGE:-zenform-robot:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      EXTRAS: ""
      LAWS: ${LAWS:-}  # a user's law packages to build in (docs/containers.md)
  init: true
  stop_signal: SIGTERM

services:
  # Not called `router`: on a network shared with the world host's project, that name is the other router's.
  host-router:
    <<: *zenform
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "${UPSTREAM:?UPSTREAM: the world host's router, e.g. tcp/10.0.0.1:7447}",
              "--lease-ms", "1000"]

  robot:
    <<: *zenform
    command: ["robot", "--join", "--connect", "tcp/host-router:7447", "--lease-ms", "1000"]
    restart: on-failure
    depends_on: [host-router]
