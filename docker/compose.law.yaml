# A user's law without rebuilding the image: the directory that holds the law's package, mounted
# read-only into the world and the robots and put on their PYTHONPATH. An override of compose.yaml:
#
#   LAW_DIR=$PWD/examples/mylaw SCENARIO=/opt/law/scenarios/ring.toml \
#     docker compose -p zenform -f docker/compose.yaml -f docker/compose.law.yaml up --scale robot=9 \
#     --abort-on-container-exit --exit-code-from world
#
# LAW_DIR (required): an absolute path, the directory with the package in it (examples/mylaw holds
# mylaw/); the world imports the law when it loads the scenario, and every robot loads it itself.
# SCENARIO may name a scenario under /opt/law, as above. To build the law into the image instead:
# LAWS (docs/containers.md).

x-law: &law
  volumes:
    - "${LAW_DIR:?LAW_DIR: the directory that holds your law's package, an absolute path}:/opt/law:ro"
  environment:
    PYTHONPATH: /opt/law

services:
  world: *law
  robot: *law
