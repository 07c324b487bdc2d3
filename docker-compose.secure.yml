# Secure mode for the compose swarm: mutual TLS between every service and the router, and
# access control written from the scenario's communication graph (see README, "Secure
# mode"). A compose file of its own, not an override: podman-compose 1.0.3 appends an
# override's command to the base one instead of replacing it. Make the certificates first
# (a throwaway CA, one directory per identity under ./runs/certs), then run the stack:
#
#   docker compose run --rm --no-deps world swarm certs runs/certs scenarios/paper16.toml
#   docker compose -f docker-compose.secure.yml up --exit-code-from world
#
# (podman-compose takes the same commands.) Each service mounts only its own directory at
# /certs, read-only, so no container holds another one's key. Plain bind mounts: no volume
# subpaths, and no one-shot service whose exit would end the stack. The router listens on
# TLS only, and the run id is compose-secure; the verdict and the recording land in
# ./runs/compose-secure. Otherwise as docker-compose.yml.
x-image: &image
  build:
    context: .
    target: runtime
    args:
      BASE: ${SWARM_BASE_IMAGE:-python:3.11-slim}
  image: swarm-runtime:latest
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
  depends_on: [router]

services:
  router:
    <<: *image
    volumes:
      - ./runs/certs/router:/certs:ro
    command: ["swarm", "router", "--listen", "tls/0.0.0.0:7447", "--secure", "/certs",
              "--scenario", "scenarios/paper16.toml", "--run", "compose-secure"]

  world:
    <<: *swarm
    volumes:
      - ./runs:/app/runs
      - ./runs/certs/world:/certs:ro
    command: ["python", "-m", "world", "--scenario", "scenarios/paper16.toml", "--out",
              "runs/compose-secure", "--recorder", "--secure", "/certs"]

  recorder:
    <<: *swarm
    volumes:
      - ./runs:/app/runs
      - ./runs/certs/recorder:/certs:ro
    command: ["python", "-m", "tools.recorder", "--scenario", "scenarios/paper16.toml",
              "--out", "runs/compose-secure/recording.mcap", "--secure", "/certs"]

  agent-1:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-1:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "1",
              "--secure", "/certs"]

  agent-2:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-2:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "2",
              "--secure", "/certs"]

  agent-3:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-3:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "3",
              "--secure", "/certs"]

  agent-4:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-4:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "4",
              "--secure", "/certs"]

  agent-5:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-5:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "5",
              "--secure", "/certs"]

  agent-6:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-6:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "6",
              "--secure", "/certs"]

  agent-7:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-7:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "7",
              "--secure", "/certs"]

  agent-8:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-8:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "8",
              "--secure", "/certs"]

  agent-9:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-9:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "9",
              "--secure", "/certs"]

  agent-10:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-10:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "10",
              "--secure", "/certs"]

  agent-11:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-11:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "11",
              "--secure", "/certs"]

  agent-12:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-12:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "12",
              "--secure", "/certs"]

  agent-13:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-13:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "13",
              "--secure", "/certs"]

  agent-14:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-14:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "14",
              "--secure", "/certs"]

  agent-15:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-15:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "15",
              "--secure", "/certs"]

  agent-16:
    <<: *swarm
    volumes:
      - ./runs/certs/agent-16:/certs:ro
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "16",
              "--secure", "/certs"]
