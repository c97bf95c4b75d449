# shearloop deployment: Zenoh router (auth + ACL), simulation server, controller, web viewer,
# MCAP recorder; "controller-swap" (profile "swap") shows a live controller swap.
#
#   docker/build-base.sh && docker/gen-secrets.sh
#   cp .env.example docker/.env            # optional: SCENE, SESSION, CONTROLLER, ...
#   docker-compose -f docker/compose.yaml build
#   docker-compose -f docker/compose.yaml up -d
#   docker-compose -f docker/compose.yaml --profile swap up -d controller-swap
#   docker-compose -f docker/compose.yaml down     # recorder closes its MCAP on SIGTERM
#
# Written for the Compose Specification (docker compose v2, docker-compose >= 1.28).

x-common: &common
  image: ${SHEARLOOP_IMAGE:-shearloop:latest}
  init: true
  environment:
    SESSION: ${SESSION:-demo}
  logging:
    driver: json-file
    options: { max-size: "10m", max-file: "3" }

services:
  router:
    <<: *common
    build:
      context: .
      dockerfile: Dockerfile
      args:
        BASE: ${BASE_IMAGE:-shearloop-base:bookworm}
    entrypoint: ["python", "/opt/shearloop/zenoh_router.py"]
    command: ["/etc/shearloop/router.json5"]
    volumes:
      - ./zenoh/router.json5:/etc/shearloop/router.json5:ro
    secrets: [zenoh_users]
    ports:
      - "127.0.0.1:${ROUTER_PORT:-7447}:7447"
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "/opt/shearloop/probe.py", "tcp", "127.0.0.1", "7447"]
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 5s

  recorder:
    <<: *common
    # one file per start, so that a restarted recorder never overwrites a finished recording
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        exec shearloop record --session "$$SESSION"
        --out "/data/recordings/$$SESSION-$$(date -u +%Y%m%dT%H%M%SZ).mcap"
        --zenoh-config /run/secrets/zenoh_recorder
    volumes:
      - recordings:/data/recordings
    secrets: [zenoh_recorder]
    depends_on:
      router: { condition: service_healthy }
    restart: unless-stopped
    stop_grace_period: 20s

  sim:
    <<: *common
    command:
      - sim-server
      # default: the particle engine (N = 50), paced at 0.04 x real time (physical_rate 1: one
      # unit of strain in 25 s; the engine does one in 12-18 s on a free core), achieved factor
      # logged every 30 s; SCENE=extruder-surrogate RTF=0.1 runs the surrogate (20 ticks/s), MODE=max
      # runs as fast as the engine can
      - --scene=${SCENE:-extruder-live}
      - --session=${SESSION:-demo}
      - --mode=${MODE:-realtime}
      - --rtf=${RTF:-0.04}
      - --duration=${DURATION:-100000}
      - --wait-controller=${WAIT_CONTROLLER:-60}
      - --zenoh-config=/run/secrets/zenoh_sim
    secrets: [zenoh_sim]
    depends_on:
      router: { condition: service_healthy }
      recorder: { condition: service_started }
    restart: unless-stopped
    stop_grace_period: 15s
    healthcheck:
      test: ["CMD", "python", "/opt/shearloop/probe.py", "alive", "shearloop/${SESSION:-demo}/sim/alive",
             "--config", "/run/secrets/zenoh_sim"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 20s

  controller:
    <<: *common
    command: &controller_cmd
      - controller
      - --plugin=${CONTROLLER:-pid}
      - --session=${SESSION:-demo}
      - --id=main
      - --zenoh-config=/run/secrets/zenoh_controller
    secrets: [zenoh_controller]
    depends_on:
      router: { condition: service_healthy }
    # on-failure: a crashed controller comes back (the server is in fail-safe meanwhile); one that
    # yielded to a newcomer (live swap) exits 0 and stays down
    restart: on-failure
    stop_grace_period: 10s
    healthcheck:
      test: ["CMD", "python", "/opt/shearloop/probe.py", "alive", "shearloop/${SESSION:-demo}/controller/alive/main",
             "--config", "/run/secrets/zenoh_controller"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  controller-swap:
    <<: *common
    profiles: ["swap"]
    command:
      - controller
      - --plugin=${SWAP_CONTROLLER:-gain-scheduled}
      - --session=${SESSION:-demo}
      - --id=swap
      - --zenoh-config=/run/secrets/zenoh_controller
    secrets: [zenoh_controller]
    depends_on:
      router: { condition: service_healthy }
    restart: on-failure
    stop_grace_period: 10s
    healthcheck:
      test: ["CMD", "python", "/opt/shearloop/probe.py", "alive", "shearloop/${SESSION:-demo}/controller/alive/swap",
             "--config", "/run/secrets/zenoh_controller"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  viewer:
    <<: *common
    command:
      - viewer
      - --session=${SESSION:-demo}
      - --serve-web
      - --bind=0.0.0.0   # rerun >= 0.47 listens on 127.0.0.1 unless told: the published ports need all addresses
      - --web-port=9090
      - --grpc-port=9876
      - --memory-limit=${VIEWER_MEMORY_LIMIT:-256MiB}
      - --public-ports=${VIEWER_PORT:-9090}:${VIEWER_GRPC_PORT:-9876}   # the address it logs on start
      - --zenoh-config=/run/secrets/zenoh_viewer
    secrets: [zenoh_viewer]
    ports:
      - "127.0.0.1:${VIEWER_PORT:-9090}:9090"   # web viewer
      - "127.0.0.1:${VIEWER_GRPC_PORT:-9876}:9876"   # Rerun gRPC stream the page connects to
    depends_on:
      router: { condition: service_healthy }
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "/opt/shearloop/probe.py", "tcp", "127.0.0.1", "9090"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

volumes:
  recordings:

secrets:
  zenoh_users: { file: ./.secrets/zenoh_users.txt }
  zenoh_sim: { file: ./.secrets/zenoh-sim.json5 }
  zenoh_controller: { file: ./.secrets/zenoh-controller.json5 }
  zenoh_viewer: { file: ./.secrets/zenoh-viewer.json5 }
  zenoh_recorder: { file: ./.secrets/zenoh-recorder.json5 }
