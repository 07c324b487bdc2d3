# One image for every process of a run: router, world, agents.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY swarm_runtime ./swarm_runtime
COPY agent ./agent
COPY world ./world
COPY tools ./tools
COPY scenarios ./scenarios
RUN pip install --no-cache-dir .
CMD ["swarm", "--help"]
