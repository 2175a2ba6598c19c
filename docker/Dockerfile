# zenform in a container: one image for every role (router, world, recorder, robot, relay).
#   docker build -f docker/Dockerfile -t zenform:latest .                          (from the repository root)
#   docker build -f docker/Dockerfile --build-arg EXTRAS= -t zenform-robot:latest .   (slim: no `zenform plot`)
# EXTRAS are the project's optional dependencies to install: `plot` (matplotlib, for `zenform plot`)
# by default; empty for a robot host, which needs only the core (docs/containers.md, measured).
FROM python:3.11-slim

ARG EXTRAS=plot

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

WORKDIR /opt/zenform
# The dependencies first, from pyproject.toml alone: a layer that a change to the code keeps.
COPY pyproject.toml ./
RUN python -c "import tomllib, sys; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + [r for e in sys.argv[1:] for r in p['optional-dependencies'][e]]))" \
      $(echo "$EXTRAS" | tr ',' ' ') > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt
COPY README.md ./
COPY protocol ./protocol
COPY agents ./agents
COPY world ./world
COPY zenform ./zenform
COPY scenarios ./scenarios
RUN pip install --no-deps ".${EXTRAS:+[$EXTRAS]}" \
 && pip check \
 && rm -rf build ./*.egg-info \
 && useradd --create-home --uid 10001 zenform \
 && mkdir -p /data \
 && chown zenform /data

# Never root: a robot needs no privileges. /data is where the recorder writes (a volume).
USER zenform
WORKDIR /home/zenform
ENTRYPOINT ["zenform"]
CMD ["--help"]
