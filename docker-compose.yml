# scenarios/paper16.toml as containers: a Zenoh router, the world, the recorder and one service
# per agent (16 agents), from one image. Case study of the paper: 16 omnidirectional robots, 5
# clusters, k = 3.
#
# Written by `swarm compose scenarios/paper16.toml --out docker-compose.yml`: change the
# scenario or the generator (swarm_runtime/runtime/compose.py) and write it again, rather than
# edit this file.
#
#   docker compose up --exit-code-from world        (or podman-compose, the same flags)
#
# The exit code is then the world's: 0 when every task and observer bound held on a certified
# design, 4 when they held on one that is not, 1 when one failed, 3 when the run was aborted or
# stopped early (see docs/runtime.md). Without --exit-code-from, compose exits with the code of
# the first container to stop, an agent.
#
# Every process connects to the router (SWARM_CONNECT, as a client: SWARM_MODE), which the
# others wait for until it is healthy; the run id (SWARM_RUN, compose) keeps this run's keys
# apart. The world writes its verdict, and the recorder its recording, to ./runs/compose
# (mounted; created if missing). The processes run as the image's user swarm (uid 10001), which
# must be able to write ./runs. Each service runs under an init (init: true), which passes
# `docker stop`'s SIGTERM on: the world then ends its tick and writes the verdict, the recorder
# closes its file with its summary. SWARM_BASE_IMAGE picks the base image (python:3.11-slim
# unless set; see Dockerfile).
x-image: &image
  build:
    context: .
    target: runtime
    args:
      BASE: ${SWARM_BASE_IMAGE:-python:3.11-slim}
      SCENARIOS: scenarios/paper16.toml
      VERSION: 0.1.0
  image: swarm-runtime:paper16
  init: true
  environment:
    PYTHONUNBUFFERED: "1"
    # The connection settings every process of the run reads (a flag would win):
    SWARM_RUN: compose
    SWARM_MODE: client
    SWARM_CONNECT: tcp/router:7447
    # At most this many times real time (the world's --pace; max: as fast as it goes).
    SWARM_PACE: ${SWARM_PACE:-max}
    # How each process shares the cores (--scheduling): batch (SCHED_BATCH) or inherit.
    SWARM_SCHEDULING: ${SWARM_SCHEDULING:-batch}

x-swarm: &swarm
  <<: *image
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    <<: *image
    command: ["swarm", "router", "--listen", "tcp/0.0.0.0:7447"]
    healthcheck:
      test: ["CMD-SHELL",
             "python -c \"import socket; socket.create_connection(('127.0.0.1', 7447))\""]
      interval: 1s
      timeout: 5s
      retries: 60

  world:
    <<: *swarm
    volumes:
      - ./runs:/app/runs
    command: ["swarm", "world", "--scenario", "scenarios/paper16.toml", "--out", "runs/compose",
              "--recorder"]

  recorder:
    <<: *swarm
    volumes:
      - ./runs:/app/runs
    command: ["swarm", "record", "--scenario", "scenarios/paper16.toml",
              "--out", "runs/compose/recording.mcap"]

  agent-1:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "1"]

  agent-2:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "2"]

  agent-3:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "3"]

  agent-4:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "4"]

  agent-5:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "5"]

  agent-6:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "6"]

  agent-7:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "7"]

  agent-8:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "8"]

  agent-9:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "9"]

  agent-10:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "10"]

  agent-11:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "11"]

  agent-12:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "12"]

  agent-13:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "13"]

  agent-14:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "14"]

  agent-15:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "15"]

  agent-16:
    <<: *swarm
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "16"]
