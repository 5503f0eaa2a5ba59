# The secure profile for the compose stack: mutual TLS on the router's only
# endpoint and default-deny access control (palro_svc/bus/secure.py). A
# one-shot `secure-init` runs `palro secure init` into the volume `secure`
# (only if it holds no profile yet); the router loads router.json5 and each
# service joins with its own role's config, the cli container as the operator.
#
#   docker-compose -f docker-compose.yml -f docker/compose.secure.yml up -d
#   docker-compose -f docker-compose.yml -f docker/compose.secure.yml run --rm cli demo
#   docker-compose -f docker-compose.yml -f docker/compose.secure.yml run --rm \
#       -e PALRO_ZENOH_CONFIG=/secure/viewer.json5 cli status --once      # watch only
#
# With host networking, stack docker/compose.host.yml and then
# docker/compose.secure-host.yml after it (in that order).
#
# The profile is made once per volume: `docker-compose ... down -v` (or
# `docker volume rm <project>_secure`) and `up` make a new CA and new
# certificates. The certificates name the router as `router`, 127.0.0.1 and
# localhost, plus PALRO_SECURE_HOSTS (space separated names or addresses by
# which other machines reach this host); the role files connect to
# tls/127.0.0.1:PALRO_PORT, i.e. they work as they are on this host with
# host networking. Take a file out for a process elsewhere with
#   docker-compose ... run --rm -T --entrypoint cat cli /secure/viewer.json5 > viewer.json5
# (the `cat` keeps it byte for byte; chmod 600 it).
#
# Every container of the stack mounts the whole volume read-only: the access
# control separates what each service may do on the bus, not what one
# container could read from the volume (it holds every role's key and the
# CA's). Where the services are not equally trusted, make the profile with
# `palro secure init` on a trusted machine and give each one only its file
# (README, "Many machines").
version: "3.8"

x-secure-volume: &secure-volume
  - secure:/secure:ro

services:
  secure-init:
    image: palro:latest
    restart: "no"
    network_mode: none
    entrypoint: ["sh", "-c"]
    environment:
      PALRO_ROBOT: ${PALRO_ROBOT:-r1}
      PALRO_PORT: ${PALRO_PORT:-7447}
      PALRO_SECURE_HOSTS: ${PALRO_SECURE_HOSTS:-}
    # $$ is a literal $ for the shell (compose interpolates ${...} itself).
    command:
      - >-
        if [ -f /secure/router.json5 ]; then echo "secure-init: /secure holds a profile, kept";
        else exec palro secure init /secure --robot "$$PALRO_ROBOT" --port "$$PALRO_PORT"
        --host 127.0.0.1 --host router $$(for h in $$PALRO_SECURE_HOSTS; do printf ' --host %s' "$$h"; done);
        fi
    volumes:
      - secure:/secure

  router:
    # The process's own config comes from the command line; the environment's
    # (the viewer's, connecting to 127.0.0.1) is for the healthcheck only,
    # and an empty PALRO_CONNECT keeps the router from dialling itself.
    command: ["router", "--zenoh-config", "/secure/router.json5", "--listen", "tls/0.0.0.0:${PALRO_PORT:-7447}"]
    environment:
      PALRO_CONNECT: ""
      PALRO_ZENOH_CONFIG: /secure/viewer.json5
    volumes: *secure-volume
    depends_on:
      secure-init:
        condition: service_completed_successfully

  sim:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/sim.${PALRO_ROBOT:-r1}.json5
    volumes: *secure-volume

  recorder:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/recorder.${PALRO_ROBOT:-r1}.json5
    volumes: *secure-volume

  trainer:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/trainer.json5
    volumes: *secure-volume

  generator:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/generator.${PALRO_ROBOT:-r1}.json5
    volumes: *secure-volume

  coordinator:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/coordinator.${PALRO_ROBOT:-r1}.json5
    volumes: *secure-volume

  listener:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/listener.${PALRO_ROBOT:-r1}.json5
    volumes: *secure-volume

  # The live view reads everything and commands nothing.
  viewer:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/viewer.json5
    volumes: *secure-volume

  # The person at the CLI: everything. `-e PALRO_ZENOH_CONFIG=/secure/viewer.json5`
  # (or another role's file) for a narrower one.
  cli:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/operator.json5
    volumes: *secure-volume

volumes:
  secure:
