# The demo in containers, with no robot: a zenoh router (pepper-pomdp router),
# the dialogue service with its live view, a virtual Pepper playing the
# paper's scenario, and the bridge between the two, on a private network.
#
#   docker compose -f deploy/docker/compose.demo.yaml up --build
#
# It prints the live view's address (http://127.0.0.1:8470/ by default; set
# PEPPER_VIEW_PORT for another port of the host): open it, and watch Pepper
# greet, talk and say goodbye. Ctrl-C stops it;
#   docker compose -f deploy/docker/compose.demo.yaml down
# removes the containers.
#
# A file of its own, not a profile of compose.yaml: that file requires
# PEPPER_ROBOT_URL (a real robot), and compose checks every variable of a file
# whichever profile is asked for.
#
# Only the live view is published, on the HOST'S LOOPBACK only
# (127.0.0.1:8470). The router and the virtual Pepper listen on every
# interface of their containers, which only the other containers reach.

x-pepper: &pepper
  build:
    context: ../..
    dockerfile: deploy/docker/Dockerfile
  image: pepper-pomdp:latest
  read_only: true
  tmpfs:
    - /tmp
  cap_drop:
    - ALL
  security_opt:
    - no-new-privileges:true

services:
  zenoh-router:
    <<: *pepper
    # router.json5 as installed with the package: tcp/0.0.0.0:7447 in its container.
    command: ["router", "--config", "plain"]

  pepper-pomdp:
    <<: *pepper
    # Says where the page is (inside, the view listens on every interface of the
    # container: --allow-open; outside, only the host's loopback reaches it), then serves.
    entrypoint:
      - "sh"
      - "-c"
      - >-
        echo "live view: http://127.0.0.1:${PEPPER_VIEW_PORT:-8470}/ (the dialogue starts when the bridge is up)";
        exec pepper-pomdp serve --zenoh-config /etc/pepper-pomdp/zenoh.json5
        --view-listen 0.0.0.0:8470 --allow-open
    volumes:
      - ../zenoh/service-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    ports:
      - "127.0.0.1:${PEPPER_VIEW_PORT:-8470}:8470"
    depends_on:
      - zenoh-router

  virtual-pepper:
    <<: *pepper
    # NAOqi's services with a scripted user; the scenario starts when the bridge subscribes.
    command: ["virtual-pepper", "--listen", "tcp://0.0.0.0:9559", "--scenario", "paper"]
    healthcheck:
      disable: true  # it has no watchdog loop, so no heartbeat file

  pepper-bridge:
    <<: *pepper
    entrypoint: ["pepper-bridge"]
    command: ["--robot-url", "tcp://virtual-pepper:9559", "--robot", "r1",
              "--zenoh-config", "/etc/pepper-pomdp/zenoh.json5"]
    volumes:
      - ../zenoh/bridge-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    depends_on:
      - virtual-pepper
      - pepper-pomdp
