# scenarios/paper16.toml as containers: a Zenoh router, the world, the recorder and one service
# per agent (16 agents), from one image. Case study of the paper: 16 omnidirectional robots, 5
# clusters, k = 3.
#
# Written by `swarm compose scenarios/paper16.toml --secure --out docker-compose.secure.yml`:
# change the scenario or the generator (swarm_runtime/runtime/compose.py) and write it again,
# rather than edit this file.
#
# Secure mode: mutual TLS between every service and the router, and access control written from
# the scenario's communication graph (docs/security.md). A compose file of its own, not an
# override: podman-compose 1.0.3 appends an override's command to the base one instead of
# replacing it. Make the certificates first (a throwaway CA, one directory per identity under
# runs/certs), with the plain compose file of the scenario (docker-compose.yml; a service of
# this file mounts directories the command has yet to make), then run the stack:
#
#   docker compose run --rm --no-deps world swarm certs runs/certs scenarios/paper16.toml
#   docker compose -f docker-compose.secure.yml up --exit-code-from world
#
# (podman-compose takes the same commands.) Each service mounts only its own directory at
# /certs, read-only, so no container holds another one's key. Plain bind mounts: no volume
# subpaths, and no one-shot service whose exit would end the stack. The router listens on TLS
# only.
#
# The exit code is then the world's: 0 when every task and observer bound held on a certified
# design, 4 when they held on one that is not, 1 when one failed, 3 when the run was aborted or
# stopped early (see docs/runtime.md). Without --exit-code-from, compose exits with the code of
# the first container to stop, an agent.
#
# Every process connects to the router (SWARM_CONNECT, as a client: SWARM_MODE), which the
# others wait for until it is healthy; the run id (SWARM_RUN, compose-secure) keeps this run's
# keys apart. The world writes its verdict, and the recorder its recording, to
# ./runs/compose-secure (mounted; created if missing). The processes run as the image's user
# swarm (uid 10001), which must be able to write ./runs. Each service runs under an init (init:
# true), which passes `docker stop`'s SIGTERM on: the world then ends its tick and writes the
# verdict, the recorder closes its file with its summary. SWARM_BASE_IMAGE picks the base image
# (python:3.11-slim unless set; see Dockerfile).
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
    SWARM_RUN: compose-secure
    SWARM_MODE: client
    SWARM_CONNECT: tls/router:7447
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
    volumes:
      - ./runs/certs/router:/certs:ro
    command: ["swarm", "router", "--listen", "tls/0.0.0.0:7447", "--secure", "/certs",
              "--scenario", "scenarios/paper16.toml", "--run", "compose-secure"]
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
      - ./runs/certs/world:/certs:ro
    command: ["swarm", "world", "--scenario", "scenarios/paper16.toml",
              "--out", "runs/compose-secure", "--recorder", "--secure", "/certs"]

  recorder:
    <<: *swarm
    volumes:
      - ./runs:/app/runs
      - ./runs/certs/recorder:/certs:ro
    command: ["swarm", "record", "--scenario", "scenarios/paper16.toml",
              "--out", "runs/compose-secure/recording.mcap", "--secure", "/certs"]

  agent-1:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-1:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "1",
              "--secure", "/certs"]

  agent-2:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-2:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "2",
              "--secure", "/certs"]

  agent-3:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-3:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "3",
              "--secure", "/certs"]

  agent-4:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-4:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "4",
              "--secure", "/certs"]

  agent-5:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-5:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "5",
              "--secure", "/certs"]

  agent-6:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-6:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "6",
              "--secure", "/certs"]

  agent-7:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-7:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "7",
              "--secure", "/certs"]

  agent-8:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-8:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "8",
              "--secure", "/certs"]

  agent-9:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-9:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "9",
              "--secure", "/certs"]

  agent-10:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-10:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "10",
              "--secure", "/certs"]

  agent-11:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-11:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "11",
              "--secure", "/certs"]

  agent-12:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-12:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "12",
              "--secure", "/certs"]

  agent-13:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-13:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "13",
              "--secure", "/certs"]

  agent-14:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-14:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "14",
              "--secure", "/certs"]

  agent-15:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-15:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "15",
              "--secure", "/certs"]

  agent-16:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-16:/certs:ro
    command: ["swarm", "agent", "--scenario", "scenarios/paper16.toml", "--id", "16",
              "--secure", "/certs"]
