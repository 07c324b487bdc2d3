# Secure mode for the compose swarm: mutual TLS between every service and the router,
# and access control written from the scenario's communication graph (see README,
# "Secure mode"). It overrides the commands of docker-compose.yml:
#
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up --abort-on-container-exit
#
# The certs service makes a throwaway CA and one certificate per service into the certs
# volume, then exits; every other service starts after it and reads its own certificate
# from /certs. The router listens on TLS only, and the run id is compose-secure.
x-certs: &certs
  volumes:
    - certs:/certs:ro
  depends_on:
    certs:
      condition: service_completed_successfully

services:
  certs:
    image: swarm-runtime:latest
    build: .
    command: ["swarm", "certs", "/certs", "scenarios/paper16.toml"]
    volumes:
      - certs:/certs

  router:
    <<: *certs
    command: ["swarm", "router", "--listen", "tls/0.0.0.0:7447", "--secure", "/certs",
              "--scenario", "scenarios/paper16.toml", "--run", "compose-secure"]

  world:
    <<: *certs
    command: ["python", "-m", "world", "--scenario", "scenarios/paper16.toml", "--run",
              "compose-secure", "--mode", "client", "--connect", "tls/router:7447", "--out",
              "runs/compose-secure", "--recorder", "--secure", "/certs"]

  recorder:
    <<: *certs
    command: ["python", "-m", "tools.recorder", "--scenario", "scenarios/paper16.toml",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--out", "runs/compose-secure/recording.mcap", "--secure", "/certs"]

  agent-1:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "1",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-2:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "2",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-3:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "3",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-4:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "4",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-5:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "5",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-6:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "6",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-7:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "7",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-8:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "8",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-9:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "9",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-10:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "10",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-11:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "11",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-12:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "12",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-13:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "13",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-14:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "14",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-15:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "15",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-16:
    <<: *certs
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "16",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

volumes:
  certs:
