# Host networking for the whole stack, as on a robot's own computer: every
# container shares the host's network, so the services reach the robot's
# network and the router is at PALRO_ROUTER_HOST:PALRO_PORT on the host. The
# default 127.0.0.1 keeps all traffic on loopback (the compose test uses it);
# PALRO_ROUTER_HOST=0.0.0.0 lets other machines join (then use the secure
# profile). Multicast scouting stays off (palro's default).
#
#   docker-compose -f docker-compose.yml -f docker/compose.host.yml up -d
version: "3.8"

x-host: &host
  network_mode: host
  environment:
    PALRO_CONNECT: tcp/127.0.0.1:${PALRO_PORT:-7447}

services:
  router:
    <<: *host
    command: ["router", "--listen", "tcp/${PALRO_ROUTER_HOST:-127.0.0.1}:${PALRO_PORT:-7447}"]
  sim: *host
  recorder: *host
  trainer: *host
  generator: *host
  coordinator: *host
  listener: *host
  viewer: *host
  cli: *host
