# The secure profile with host networking: after docker/compose.host.yml and
# docker/compose.secure.yml, so that the services reach the router's TLS
# endpoint on the host's loopback instead of the bridge network's `router`.
#
#   docker-compose -f docker-compose.yml -f docker/compose.host.yml \
#       -f docker/compose.secure.yml -f docker/compose.secure-host.yml up -d
#
# The router listens on tls/PALRO_ROUTER_HOST:PALRO_PORT (default
# 127.0.0.1:7447); 0.0.0.0 lets other machines join, with a role file each
# and PALRO_SECURE_HOSTS naming this host as they reach it.
version: "3.8"

x-connect: &connect
  environment:
    PALRO_CONNECT: tls/127.0.0.1:${PALRO_PORT:-7447}

services:
  router:
    command: ["router", "--zenoh-config", "/secure/router.json5",
              "--listen", "tls/${PALRO_ROUTER_HOST:-127.0.0.1}:${PALRO_PORT:-7447}"]
  sim: *connect
  recorder: *connect
  trainer: *connect
  generator: *connect
  coordinator: *connect
  listener: *connect
  viewer: *connect
  cli: *connect
