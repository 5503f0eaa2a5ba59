# The secure profile for the compose stack: mutual TLS on the router's only
# endpoint and default-deny access control (palro_svc/bus/secure.py). A
# one-shot `secure-init` runs `palro secure init` into the volume `secure`
# (only if it holds no profile yet) and copies each service's own role file
# into that service's volume `secure-<service>`; the router loads
# router.json5 and each service joins with its own role's config, the cli
# container as the operator (it also holds the viewer's file).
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
#   docker-compose ... run --rm -T --entrypoint cat secure-init /secure/viewer.json5 > viewer.json5
# (the `cat` keeps it byte for byte; chmod 600 it).
#
# Each container of the stack mounts only its own volume, read-only: it
# holds that service's role file and nothing else (the router's also the
# viewer's, for its healthcheck), so a broken-into container gives away one
# role's key, never the CA's or another role's; only secure-init mounts
# the whole profile. Replace a role's key (a leaked one is then refused;
# the router rereads its config, the other services go on) and give the
# service its new file:
#   docker-compose ... run --rm --entrypoint palro secure-init secure rotate /secure generator
#   docker-compose ... run --rm secure-init            # copies the new files
#   docker-compose ... restart generator
# (`secure revoke /secure ROLE` refuses a role until it is rotated).
version: "3.8"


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
    # Each file goes to its service's volume by a rename, so that the
    # router, which rereads router.json5 when it changes, never reads half
    # a file.
    command:
      - >-
        set -e;
        if [ -f /secure/router.json5 ]; then echo "secure-init: /secure holds a profile, kept";
        else palro secure init /secure --robot "$$PALRO_ROBOT" --port "$$PALRO_PORT"
        --host 127.0.0.1 --host router $$(for h in $$PALRO_SECURE_HOSTS; do printf ' --host %s' "$$h"; done);
        fi;
        give() { to=/deploy/$$1; shift; for f in "$$@"; do
        cp -p "/secure/$$f" "$$to/.$$f.new"; mv "$$to/.$$f.new" "$$to/$$f"; done; };
        r=$$PALRO_ROBOT;
        give router router.json5 viewer.json5; give sim sim.$$r.json5; give recorder recorder.$$r.json5;
        give trainer trainer.json5; give generator generator.$$r.json5; give coordinator coordinator.$$r.json5;
        give listener listener.$$r.json5; give viewer viewer.json5; give cli operator.json5 viewer.json5;
        echo "secure-init: each service's volume holds its own role's file"
    volumes:
      - secure:/secure
      - secure-router:/deploy/router
      - secure-sim:/deploy/sim
      - secure-recorder:/deploy/recorder
      - secure-trainer:/deploy/trainer
      - secure-generator:/deploy/generator
      - secure-coordinator:/deploy/coordinator
      - secure-listener:/deploy/listener
      - secure-viewer:/deploy/viewer
      - secure-cli:/deploy/cli

  router:
    # The process's own config comes from the command line; the environment's
    # (the viewer's, connecting to 127.0.0.1) is for the healthcheck only,
    # and an empty PALRO_CONNECT keeps the router from dialling itself.
    command: ["router", "--zenoh-config", "/secure/router.json5", "--listen", "tls/0.0.0.0:${PALRO_PORT:-7447}"]
    environment:
      PALRO_CONNECT: ""
      PALRO_ZENOH_CONFIG: /secure/viewer.json5
    volumes: ["secure-router:/secure:ro"]
    depends_on:
      secure-init:
        condition: service_completed_successfully

  sim:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/sim.${PALRO_ROBOT:-r1}.json5
    volumes: ["secure-sim:/secure:ro"]

  recorder:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/recorder.${PALRO_ROBOT:-r1}.json5
    volumes: ["secure-recorder:/secure:ro"]

  trainer:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/trainer.json5
    volumes: ["secure-trainer:/secure:ro"]

  generator:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/generator.${PALRO_ROBOT:-r1}.json5
    volumes: ["secure-generator:/secure:ro"]

  coordinator:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/coordinator.${PALRO_ROBOT:-r1}.json5
    volumes: ["secure-coordinator:/secure:ro"]

  listener:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/listener.${PALRO_ROBOT:-r1}.json5
    volumes: ["secure-listener:/secure:ro"]

  # The live view reads everything and commands nothing.
  viewer:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/viewer.json5
    volumes: ["secure-viewer:/secure:ro"]

  # The person at the CLI: everything. `-e PALRO_ZENOH_CONFIG=/secure/viewer.json5`
  # (or another role's file) for a narrower one.
  cli:
    environment:
      PALRO_CONNECT: tls/router:${PALRO_PORT:-7447}
      PALRO_ZENOH_CONFIG: /secure/operator.json5
    volumes: ["secure-cli:/secure:ro"]

volumes:
  secure:
  secure-router:
  secure-sim:
  secure-recorder:
  secure-trainer:
  secure-generator:
  secure-coordinator:
  secure-listener:
  secure-viewer:
  secure-cli:
