# The palro stack on one host: a router and one container per service, each
# running the same `palro ...` command the process-level tests run. Every
# service joins the bus as a client of the router; nothing else is shared
# between them (each store is its service's own volume).
#
#   docker compose up -d        # the stack
#   docker compose run --rm cli demo --connect tcp/router:7447 --out /data/report
version: "3.8"

x-palro: &palro
  build: .
  image: palro:latest
  restart: unless-stopped
  environment:
    PALRO_CONNECT: tcp/router:7447
    PALRO_MODE: client
    PALRO_ROBOT: r1
    PALRO_DATA: /data
  depends_on:
    - router

services:
  router:
    build: .
    image: palro:latest
    restart: unless-stopped
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "7447:7447"

  sim:
    <<: *palro
    command: ["sim"]

  recorder:
    <<: *palro
    command: ["recorder"]
    volumes:
      - demos:/data

  trainer:
    <<: *palro
    command: ["trainer"]
    volumes:
      - models:/data

  generator:
    <<: *palro
    command: ["generator", "--rate", "50"]

  # A shell for one-off commands against the stack (not started by `up`).
  cli:
    <<: *palro
    restart: "no"
    profiles: ["cli"]
    command: ["status", "--once"]
    volumes:
      - reports:/data

volumes:
  demos:
  models:
  reports:
