# The palro stack on one host: a router and a service per process, each the
# same `palro ...` command the process-level tests run. Every service joins
# the bus as a client of the router; nothing else is shared between them.
version: "3.8"

x-palro: &palro
  build: .
  image: palro:latest
  restart: unless-stopped
  environment:
    PALRO_CONNECT: tcp/router:7447
    PALRO_MODE: client
    PALRO_ROBOT: r1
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
