# One image for every process of a run: router, world, agents, recorder.
#
#   docker build -t swarm-runtime .                       # on python:3.11-slim
#   docker build --build-arg BASE=IMAGE -t swarm-runtime .  # on any Debian-like image with
#                                                         # python3 and python3-venv
#
# Target "runtime" (the default the compose file builds) has no viewers; target "full" adds
# Rerun and matplotlib, for `swarm analyze` and `swarm replay` inside a container.
ARG BASE=python:3.11-slim
FROM ${BASE} AS runtime
WORKDIR /app
ENV PATH=/opt/swarm/bin:$PATH PYTHONUNBUFFERED=1
COPY pyproject.toml README.md ./
COPY swarm_runtime ./swarm_runtime
COPY agent ./agent
COPY world ./world
COPY tools ./tools
COPY scenarios ./scenarios
RUN python3 -m venv /opt/swarm \
 && pip install --no-cache-dir . \
 && python -c "from swarm_runtime import kernels; kernels.warm()"
CMD ["swarm", "--help"]

FROM runtime AS full
RUN pip install --no-cache-dir '.[viz,analysis]'
