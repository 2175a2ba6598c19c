# compose.yaml in secure mode: mutual TLS, passwords and access rules from a DIR made by
# `zenform secure init` (docs/secure.md), mounted read-only in every container as the secret
# /run/secrets/zenform. Containers dial the router by its service name, so the DIR names it:
#
#   zenform secure init sec/ --robots 9 --hosts router          # then move sec/ca.key off this host
#   sudo chown -R 10001:10001 sec/     # the image's user reads the keys (rootless podman: podman unshare chown)
#   SECURE_DIR=$PWD/sec docker compose -f docker/compose.secure.yaml up --abort-on-container-exit --exit-code-from world
#
# A secure robot's slot is the one its certificate names (no --join): one `robots` container runs
# slots IDS (default 0-8) as one process each and restarts a robot that dies. Variables: SECURE_DIR
# (required, an absolute path), IMAGE, ROBOTS and IDS (together: ROBOTS=4 IDS=0-3), ROUTER_PORT, as
# in compose.yaml.
name: zenform-secure

x-zenform: &zenform
  image: ${IMAGE:-zenform:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      LAWS: ${LAWS:-}  # a user's law packages to build in (docs/containers.md)
  init: true
  stop_signal: SIGTERM
  secrets: [zenform]

services:
  router:
    <<: *zenform
    command: ["router", "--listen", "tls/0.0.0.0:7447", "--lease-ms", "1000", "--secure", "/run/secrets/zenform"]
    ports:
      - "${ROUTER_PORT:-7447}:7447"

  recorder:
    <<: *zenform
    command: ["record", "--connect", "tls/router:7447", "--lease-ms", "1000", "--secure", "/run/secrets/zenform",
              "-o", "/data/run.mcap"]
    volumes:
      - runs:/data
    stop_grace_period: 30s
    depends_on: [router]

  world:
    <<: *zenform
    command: ["world", "${SCENARIO:-/opt/zenform/scenarios/uniform_circle.toml}", "--robots", "${ROBOTS:-9}",
              "--connect", "tls/router:7447", "--lease-ms", "1000", "--secure", "/run/secrets/zenform",
              "--wait-recorder", "--summary-json", "/data/summary.json"]
    volumes:
      - runs:/data
    depends_on: [router, recorder]

  robots:
    <<: *zenform
    command: ["robots", "--ids", "${IDS:-0-8}", "--restart", "on-failure", "--log-dir", "/tmp/robots.logs",
              "--connect", "tls/router:7447", "--lease-ms", "1000", "--secure", "/run/secrets/zenform"]
    depends_on: [router]

secrets:
  zenform:
    file: "${SECURE_DIR:?SECURE_DIR: the absolute path of a DIR made by zenform secure init}"

volumes:
  runs: {}
