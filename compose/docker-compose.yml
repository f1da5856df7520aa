# Relay, slave and master of one live run, one container each, on one container network.
#
#   compose/setup.sh                                   # once: docker, base image, wheels, image
#   docker-compose -f compose/docker-compose.yml up    # or compose/run.sh: waits, stops the relay, reports
#
# Settings (environment variables, defaults after ':-'):
#   CONTROLLER  pd | wave | smc | aflc1 | aflc2     (aflc1)
#   ENV         free | soft | hard                  (hard)
#   DURATION    run length in s                     (10)
#   DELAY       the relay's one-way delay in s      (0.25)
#   SESSION     Zenoh session and run directory     (compose)
#   RT_PRIORITY SCHED_FIFO priority of each process (10; 0 = normal scheduling)
#   SPIN        each node spins this long before a deadline, s (0: sleep only, the nodes' default)
#   TELEOP_RUNS host directory mounted at /runs     (../runs, i.e. the repo's runs/)
#   TELEOP_UID, TELEOP_GID  owner of the files written (0:0; e.g. TELEOP_UID=$(id -u) TELEOP_GID=$(id -g))
#   TELEOP_IMAGE  image name (teleop-aflc:local); TELEOP_BASE, TELEOP_OFFLINE: build arguments
#
# Each process writes <role>.mcap into $TELEOP_RUNS/$SESSION.  The relay listens on
# tcp/0.0.0.0:7447 in peer mode; the nodes are its clients on tcp/relay:7447 (the service name);
# the handshake (hello, start, ack, stop) and both streams go through it.  Master and slave exit
# by themselves after DURATION (plus the handshake and a 0.55 s drain); the relay runs until it
# is stopped (`docker-compose stop relay` sends SIGTERM: it writes its summary and the MCAP footer).
version: "2.4"

x-node: &node
  image: ${TELEOP_IMAGE:-teleop-aflc:local}
  user: "${TELEOP_UID:-0}:${TELEOP_GID:-0}"
  cap_add: [SYS_NICE]  # SCHED_FIFO (--rt-priority); refused, and reported, where not granted
  volumes:
    - ${TELEOP_RUNS:-../runs}:/runs
  networks: [teleop]
  depends_on: [relay]
  restart: "no"
  stop_grace_period: 15s

services:
  relay:
    image: ${TELEOP_IMAGE:-teleop-aflc:local}
    build:
      context: .
      args:
        BASE: ${TELEOP_BASE:-python:3.11-slim}
        OFFLINE: ${TELEOP_OFFLINE:-0}
        SOURCE: ${TELEOP_SOURCE:-unknown}
    user: "${TELEOP_UID:-0}:${TELEOP_GID:-0}"
    cap_add: [SYS_NICE]
    volumes:
      - ${TELEOP_RUNS:-../runs}:/runs
    networks: [teleop]
    restart: "no"
    stop_grace_period: 15s
    command:
      - relay
      - --session=${SESSION:-compose}
      - --delay=${DELAY:-0.25}
      - --listen=tcp/0.0.0.0:7447
      - --out=/runs/${SESSION:-compose}
      - --spin=0
      - --rt-priority=${RT_PRIORITY:-10}
      - --log-level=WARNING

  slave:
    <<: *node
    command:
      - slave
      - --session=${SESSION:-compose}
      - --controller=${CONTROLLER:-aflc1}
      - --env=${ENV:-hard}
      - --duration=${DURATION:-10}
      - --delay=${DELAY:-0.25}
      - --connect=tcp/relay:7447
      - --zenoh-mode=client
      - --connect-timeout=30
      - --wait=60
      - --rt-priority=${RT_PRIORITY:-10}
      - --spin=${SPIN:-0}
      - --out=/runs/${SESSION:-compose}

  master:
    <<: *node
    command:
      - master
      - --session=${SESSION:-compose}
      - --controller=${CONTROLLER:-aflc1}
      - --env=${ENV:-hard}
      - --duration=${DURATION:-10}
      - --delay=${DELAY:-0.25}
      - --connect=tcp/relay:7447
      - --zenoh-mode=client
      - --connect-timeout=30
      - --wait=60
      - --rt-priority=${RT_PRIORITY:-10}
      - --spin=${SPIN:-0}
      - --out=/runs/${SESSION:-compose}

networks:
  teleop: {}
