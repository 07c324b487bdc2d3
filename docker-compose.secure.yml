# Secure mode for the compose swarm: mutual TLS between every service and the router,
# and access control written from the scenario's communication graph (see README,
# "Secure mode"). It overrides the commands of docker-compose.yml:
#
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up --abort-on-container-exit
#
# The certs service makes a throwaway CA and one directory per identity in the certs
# volume (ca.pem and that identity's certificate and key), then exits. Every other
# service starts after it and mounts only its own directory at /certs (a volume subpath,
# Docker Compose 2.23 or later), so no container holds another one's key. The router
# listens on TLS only, and the run id is compose-secure.
x-after-certs: &after-certs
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
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: router}}
    command: ["swarm", "router", "--listen", "tls/0.0.0.0:7447", "--secure", "/certs",
              "--scenario", "scenarios/paper16.toml", "--run", "compose-secure"]

  world:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: world}}
    command: ["python", "-m", "world", "--scenario", "scenarios/paper16.toml", "--run",
              "compose-secure", "--mode", "client", "--connect", "tls/router:7447", "--out",
              "runs/compose-secure", "--recorder", "--secure", "/certs"]

  recorder:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: recorder}}
    command: ["python", "-m", "tools.recorder", "--scenario", "scenarios/paper16.toml",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--out", "runs/compose-secure/recording.mcap", "--secure", "/certs"]

  agent-1:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-1}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "1",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-2:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-2}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "2",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-3:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-3}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "3",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-4:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-4}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "4",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-5:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-5}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "5",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-6:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-6}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "6",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-7:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-7}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "7",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-8:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-8}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "8",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-9:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-9}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "9",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-10:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-10}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "10",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-11:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-11}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "11",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-12:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-12}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "12",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-13:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-13}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "13",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-14:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-14}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "14",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-15:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-15}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "15",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

  agent-16:
    <<: *after-certs
    volumes:
      - {type: volume, source: certs, target: /certs, read_only: true, volume: {subpath: agent-16}}
    command: ["python", "-m", "agent", "--scenario", "scenarios/paper16.toml", "--id", "16",
              "--run", "compose-secure", "--mode", "client", "--connect", "tls/router:7447",
              "--secure", "/certs"]

volumes:
  certs:
