# The palro stack on one host: a router and one container per service, each
# running the same `palro ...` command the process-level tests run, all from
# one image (Dockerfile). Every service joins the bus as a client of the
# router; nothing else is shared between them: each store is its service's
# own volume, and a service is healthy while its liveliness token is on the
# bus (`palro health`).
#
#   docker-compose up -d                      # the stack, on its own bridge network
#   docker-compose run --rm cli demo          # the main job; report in ./compose-report/demo-report/
#   docker-compose -f docker-compose.yml -f docker/compose.host.yml up -d
#                                             # host networking (a robot's host)
#   docker-compose --profile voice up -d      # also the listener, with the host's /dev/snd
#   docker-compose --profile view up -d       # also the live 3D view (`palro view`), port 9090
#
# Priorities (docs/realtime.md): the robot asks for a real-time policy itself
# and the router and the generator for a lower one, which needs SYS_NICE
# (cap_add below; refused, they say so in their log and run at the default);
# the trainer and the viewer run nicer; cpu_shares weigh the containers the
# same way when the host's cores are contended.
#
# Environment: PALRO_ROBOT (r1), PALRO_REPORTS (./compose-report),
# PALRO_BASE / PALRO_TORCH_INDEX (build arguments, see the Dockerfile),
# PALRO_HEALTH_INTERVAL (30s); with docker/compose.host.yml also PALRO_PORT
# (7447) and PALRO_ROUTER_HOST (127.0.0.1).
version: "3.8"

x-build: &build
  context: .
  args:
    BASE: ${PALRO_BASE:-python:3.11-slim}
    TORCH_INDEX: ${PALRO_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}

x-palro: &palro
  image: palro:latest
  restart: unless-stopped
  environment: &env
    PALRO_CONNECT: tcp/router:7447
    PALRO_MODE: client
    PALRO_ROBOT: ${PALRO_ROBOT:-r1}
    PALRO_DATA: /data
  depends_on:
    router:
      condition: service_healthy

# `python -m palro_cli.health_cmds` is `palro health` without loading every command.
# Generous limits: on a loaded host a check (a Python start and a bus query)
# can take seconds, and one slow check must not mark a service unhealthy.
x-health: &health
  interval: ${PALRO_HEALTH_INTERVAL:-30s}
  timeout: 30s
  retries: 3
  start_period: 120s

services:
  router:
    build: *build
    image: palro:latest
    restart: unless-stopped
    environment: *env
    # Not published: on the bridge network the stack is reached through the
    # cli container; docker/compose.host.yml puts the router on the host.
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    # It relays every target: SCHED_FIFO 10 (below the robot's), else nice -5.
    environment:
      <<: *env
      PALRO_RT_PRIORITY: "10"
      PALRO_NICE: "-5"
    cap_add: [SYS_NICE]
    cpu_shares: 2048
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "router"]

  sim:
    <<: *palro
    command: ["sim"]
    # The control loop asks for SCHED_FIFO 20 (`palro sim --rt-priority`).
    cap_add: [SYS_NICE]
    cpu_shares: 4096
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "sim"]

  recorder:
    <<: *palro
    command: ["recorder"]
    volumes:
      - takes:/data
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "recorder"]

  trainer:
    <<: *palro
    command: ["trainer"]
    # Work that can wait: what the robot leaves idle.
    environment:
      <<: *env
      PALRO_NICE: "10"
    cpu_shares: 256
    volumes:
      - models:/data
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "trainer"]

  generator:
    <<: *palro
    command: ["generator", "--rate", "50"]
    # It makes the robot's targets: SCHED_FIFO 10, else nice -5.
    environment:
      <<: *env
      PALRO_RT_PRIORITY: "10"
      PALRO_NICE: "-5"
    cap_add: [SYS_NICE]
    cpu_shares: 2048
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "generator"]

  coordinator:
    <<: *palro
    command: ["coordinator"]
    volumes:
      - qtables:/data
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "coordinator"]

  # Spoken good/bad rewards from the host's microphone: only where there is
  # a sound device, so in a profile.
  listener:
    <<: *palro
    profiles: ["voice"]
    command: ["listen"]
    devices:
      - /dev/snd:/dev/snd
    group_add:
      - audio
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "listener"]

  # The live 3D view in a browser (`palro view`, docs/view.md): open the
  # address in its log (`docker-compose logs viewer`); PALRO_VIEW_HOST is the
  # name other machines reach this host by. A profile, like the listener:
  #   docker-compose --profile view up -d
  viewer:
    <<: *palro
    profiles: ["view"]
    command: ["view"]
    environment:
      <<: *env
      PALRO_VIEW_HOST: ${PALRO_VIEW_HOST:-localhost}
      PALRO_NICE: "10"
    cpu_shares: 256
    ports:
      - "${PALRO_VIEW_PORT:-9090}:9090"
      - "${PALRO_VIEW_GRPC_PORT:-9876}:9876"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "palro_cli.health_cmds", "-q", "viewer"]

  # One-off commands against the stack (not started by `up`):
  #   docker-compose run --rm cli demo        (report in $PALRO_REPORTS/demo)
  #   docker-compose run --rm cli status --once
  cli:
    <<: *palro
    restart: "no"
    profiles: ["cli"]
    depends_on: []
    working_dir: /reports
    command: ["status", "--once"]
    volumes:
      - ${PALRO_REPORTS:-./compose-report}:/reports

volumes:
  takes:
  models:
  qtables:
