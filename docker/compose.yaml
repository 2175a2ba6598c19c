# The paper's uniform circle as containers: a router, a router per node, a recorder, the world and
# N robots that each take a free slot (--join). Explicit endpoints, multicast scouting off
# (zenform's default). One file for docker compose, podman-compose (>= 1.6) and, through its
# deploy: sections, docker stack deploy (swarm mode). From the repository root:
#
#   docker compose -p zenform -f docker/compose.yaml up --build --abort-on-container-exit --exit-code-from world
#   ROBOTS=50 podman-compose -p zenform -f docker/compose.yaml up --scale robot=50 --abort-on-container-exit --exit-code-from world
#   docker node update --label-add zenform=world NODE && docker stack deploy -c docker/compose.yaml zenform
#
# Variables: IMAGE (default zenform:latest; a registry image works the same, e.g.
# IMAGE=registry.example.org/zenform:0.1; a swarm needs one), ROBOTS (the world's robot count and
# the robot replicas, default 9), SCENARIO (a path inside the container, default the uniform
# circle), ROUTER_PORT (the host port the router is published on, default 7447; 127.0.0.1:7447
# keeps it on loopback). The log lands in the `runs` volume (/data/run.mcap, /data/summary.json).
#
# Topology: `router` is the world host's router (published); `node-router` is a router per node
# (deploy mode global: one on every swarm node, one container under compose) linked to it; the
# robots dial `node-router`. In a swarm, router, recorder and world stay on the node labelled
# zenform=world (they share the `runs` volume there), and a robot's `node-router` is whichever
# task swarm's load balancing picks (docs/containers.md). Robots on machines outside the swarm
# join through the published port with compose.robots.yaml and UPSTREAM=tcp/<this-host>:7447.
# No top-level `name:`: docker stack deploy refuses it; give compose the project name with -p.

x-zenform: &zenform
  image: ${IMAGE:-zenform:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      LAWS: ${LAWS:-}  # a user's law packages to build in (docs/containers.md); compose.law.yaml mounts one instead
  init: true
  stop_signal: SIGTERM

# Where the world's side runs in a swarm: the one node labelled zenform=world.
x-world-node: &world-node
  placement:
    constraints: ["node.labels.zenform == world"]

services:
  router:
    <<: *zenform
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--lease-ms", "1000"]
    ports:
      - "${ROUTER_PORT:-7447}:7447"
    deploy:
      <<: *world-node
      mode: replicated
      replicas: 1
      restart_policy: {condition: any, delay: 1s}

  node-router:
    <<: *zenform
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/router:7447", "--lease-ms", "1000"]
    depends_on: [router]
    deploy:
      mode: global  # a router on every node
      restart_policy: {condition: any, delay: 1s}

  recorder:
    <<: *zenform
    # --keep-existing: a recorder restarted after a crash records beside what the first wrote
    # (/data/run.restart-1.mcap, ...) instead of overwriting it; `zenform info /data` reads them as one.
    command: ["record", "--connect", "tcp/router:7447", "--lease-ms", "1000", "-o", "/data/run.mcap",
              "--keep-existing"]
    volumes:
      - runs:/data
    stop_grace_period: 30s
    restart: on-failure
    depends_on: [router]
    deploy:
      <<: *world-node
      mode: replicated
      replicas: 1
      restart_policy: {condition: on-failure, delay: 1s}

  world:
    <<: *zenform
    command: ["world", "${SCENARIO:-/opt/zenform/scenarios/uniform_circle.toml}", "--robots", "${ROBOTS:-9}",
              "--connect", "tcp/router:7447", "--lease-ms", "1000", "--wait-recorder",
              "--summary-json", "/data/summary.json"]
    volumes:
      - runs:/data
    depends_on: [router, recorder]
    deploy:
      <<: *world-node
      mode: replicated
      replicas: 1
      restart_policy: {condition: none}  # one run: it ends when the scenario does

  robot:
    <<: *zenform
    command: ["robot", "--join", "--connect", "tcp/node-router:7447", "--lease-ms", "1000"]
    restart: on-failure
    depends_on: [node-router]
    deploy:
      mode: replicated
      replicas: ${ROBOTS:-9}
      restart_policy: {condition: on-failure, delay: 1s}

volumes:
  runs: {}
