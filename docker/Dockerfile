# zenform in a container: one image for every role (router, world, recorder, robot, relay).
#   docker build -f docker/Dockerfile -t zenform .        (from the repository root)
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/zenform
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY agents ./agents
COPY world ./world
COPY zenform ./zenform
COPY scenarios ./scenarios
RUN pip install . \
 && useradd --create-home --uid 10001 zenform \
 && mkdir -p /data \
 && chown zenform /data

# Never root: a robot needs no privileges. /data is where the recorder writes (a volume).
USER zenform
WORKDIR /home/zenform
ENTRYPOINT ["zenform"]
CMD ["--help"]
