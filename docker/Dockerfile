# zenform in a container: one image for every role (router, world, recorder, robot, relay).
#   docker build -f docker/Dockerfile -t zenform:latest .                          (from the repository root)
#   docker build -f docker/Dockerfile --build-arg EXTRAS= -t zenform-robot:latest .   (slim: no `zenform plot`)
# EXTRAS are the project's optional dependencies to install: `plot` (matplotlib, for `zenform plot`)
# by default; empty for a robot host, which needs only the core (docs/containers.md, measured).
#   docker build -f docker/Dockerfile --build-arg LAWS="examples/mylaw" -t zenform-mylaw:latest .
# LAWS are a user's control-law packages to install beside zenform, pip requirement specs separated
# by spaces: a path in the build context (the repository root), a package's directory or a wheel
# ("laws/mylaw-0.2.0-py3-none-any.whl"), or a name the package index has ("mylaw==0.2").
# It needs a builder with RUN --mount (BuildKit, Docker's default since 23; podman/buildah).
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
# A user's laws, in a layer of their own. The build context is mounted (read-only, never copied
# into a layer); a path in it is copied out to be built, and a path that is not there is refused.
ARG LAWS=
RUN --mount=type=bind,target=/context \
    set -e; specs=""; i=0; \
    for s in $LAWS; do \
      i=$((i + 1)); \
      if [ -e "/context/$s" ]; then \
        mkdir -p "/tmp/laws/$i" && cp -r "/context/$s" "/tmp/laws/$i/" && specs="$specs /tmp/laws/$i/$(basename "$s")"; \
      elif case "$s" in */*|*.whl|*.tar.gz) true;; *) false;; esac; then \
        echo "LAWS: $s: no such file or directory in the build context" >&2; exit 2; \
      else specs="$specs $s"; fi; \
    done; \
    if [ -n "$specs" ]; then pip install $specs && pip check; fi; \
    rm -rf /tmp/laws

# Never root: a robot needs no privileges. /data is where the recorder writes (a volume).
USER zenform
WORKDIR /home/zenform
ENTRYPOINT ["zenform"]
CMD ["--help"]
