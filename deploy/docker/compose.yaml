# The whole system in containers: a zenoh router, the dialogue service and
# one robot's bridge, on a private compose network.
#
#   export PEPPER_ROBOT_URL=tcp://192.0.2.20:9559     # the robot (required)
#   export PEPPER_ROBOT_ID=r1                          # its id on the bus (default r1)
#   docker compose -f deploy/docker/compose.yaml up -d --build
#   docker compose -f deploy/docker/compose.yaml ps    # health: see the Dockerfile
#   docker compose -f deploy/docker/compose.yaml logs -f pepper-pomdp
#
# Inside the compose network the router listens on every interface of its
# container (router.json5: tcp/0.0.0.0:7447), which only the other containers
# can reach. Its port is published on the HOST'S LOOPBACK only
# (127.0.0.1:7447), for local tools:
#   zenoh --mode client --connect tcp/127.0.0.1:7447 --cfg scouting/multicast/enabled:false \
#         subscribe -k 'pepper/*/state/**'
# To let bridges on other hosts in, publish "7447:7447" instead: that
# listens on EVERY INTERFACE OF THE HOST, without authentication unless you
# switch to router-acl.json5 or router-mtls.json5 (deploy/README.md).
#
# The router is zenohd from the official eclipse/zenoh image (native, with its
# plugins). The project's own image runs one too, as compose.demo.yaml does:
#   image: pepper-pomdp:latest
#   command: ["router", "--config", "plain"]
#
# For a demo without a robot: compose.demo.yaml (no PEPPER_ROBOT_URL needed).
#
# The service and the bridge are given their zenoh config with --zenoh-config;
# both client configs connect to tcp/zenoh-router:7447, the router's name on
# this network.

x-hardening: &hardening
  read_only: true
  tmpfs:
    - /tmp
  cap_drop:
    - ALL
  security_opt:
    - no-new-privileges:true
  restart: unless-stopped

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ../zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:7447:7447"
    environment:
      RUST_LOG: "${RUST_LOG:-zenoh=info}"
    restart: unless-stopped

  pepper-pomdp:
    <<: *hardening
    build:
      context: ../..
      dockerfile: deploy/docker/Dockerfile
    image: pepper-pomdp:latest
    command: ["serve", "--zenoh-config", "/etc/pepper-pomdp/zenoh.json5"]
    volumes:
      - ../zenoh/service-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
      - policies:/var/lib/pepper-pomdp
    depends_on:
      - zenoh-router

  pepper-bridge:
    <<: *hardening
    # The same image as the service (built once, then cached), run as the bridge.
    build:
      context: ../..
      dockerfile: deploy/docker/Dockerfile
    image: pepper-pomdp:latest
    entrypoint: ["pepper-bridge"]
    command:
      - "--robot-url"
      - "${PEPPER_ROBOT_URL:?set PEPPER_ROBOT_URL to the robot's address, e.g. tcp://192.0.2.20:9559}"
      - "--robot"
      - "${PEPPER_ROBOT_ID:-r1}"
      - "--zenoh-config"
      - "/etc/pepper-pomdp/zenoh.json5"
    volumes:
      - ../zenoh/bridge-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    depends_on:
      - zenoh-router
      - pepper-pomdp

volumes:
  policies:
