# More than one dialogue service, sharing the robots, in containers, with no
# robot: a zenoh router (pepper-pomdp router), the service scaled to as many
# containers as asked for, two virtual Peppers (r1, r2) playing the paper's
# scenario with their bridges, and the live view, on a private network.
#
#   docker compose -f deploy/docker/compose.fleet.yaml up --build --scale pepper-pomdp=2
#
# Every service container shares the robots ([fleet] share = true): each holds
# pepper/@service/{its zenoh id}/shared, and serves the robots that rendezvous
# hashing over the ids of the live ones gives it (docs/service.md, "More than
# one service"). The live view (http://127.0.0.1:8470/ by default; set
# PEPPER_VIEW_PORT for another port of the host) shows which one serves which
# robot, and how many each serves. Then, from another terminal:
#
#   docker compose -f deploy/docker/compose.fleet.yaml up -d --scale pepper-pomdp=3   # one more
#   docker compose -f deploy/docker/compose.fleet.yaml up -d --scale pepper-pomdp=1   # two fewer
#
# and watch the robots change hands. Ctrl-C stops it; `down` removes the
# containers. With real robots: compose.yaml's bridges, and this file's
# service and router.
#
# Only the live view is published, on the HOST'S LOOPBACK only
# (127.0.0.1:8470). The router and the virtual Peppers listen on every
# interface of their containers, which only the other containers reach. A
# scaled service publishes no port: a container's metrics (--metrics-listen,
# one port per container) are for a Prometheus on this network.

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
    # Scaled: no container_name, no published port. The configuration is the same for
    # every container, written where the read-only image lets it (a tmpfs), then served.
    entrypoint:
      - "sh"
      - "-c"
      - >-
        printf 'robots = ["*"]\nmodel = "paper"\n[fleet]\nshare = true\n[log]\nformat = "json"\n' > /tmp/service.toml;
        exec pepper-pomdp serve --config /tmp/service.toml --zenoh-config /etc/pepper-pomdp/zenoh.json5
    volumes:
      - ../zenoh/service-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    restart: unless-stopped
    depends_on:
      - zenoh-router

  view:
    <<: *pepper
    # The live view of every robot on the bus, apart from the services: it stays when they come and go.
    entrypoint:
      - "sh"
      - "-c"
      - >-
        echo "live view: http://127.0.0.1:${PEPPER_VIEW_PORT:-8470}/";
        exec pepper-pomdp view --zenoh-config /etc/pepper-pomdp/zenoh.json5
        --view-listen 0.0.0.0:8470 --allow-open
    volumes:
      - ../zenoh/service-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    ports:
      - "127.0.0.1:${PEPPER_VIEW_PORT:-8470}:8470"
    healthcheck:
      disable: true  # it has no watchdog loop, so no heartbeat file
    depends_on:
      - zenoh-router

  virtual-pepper-r1:
    <<: *pepper
    command: ["virtual-pepper", "--listen", "tcp://0.0.0.0:9559", "--scenario", "paper"]
    healthcheck:
      disable: true

  virtual-pepper-r2:
    <<: *pepper
    command: ["virtual-pepper", "--listen", "tcp://0.0.0.0:9559", "--scenario", "paper"]
    healthcheck:
      disable: true

  pepper-bridge-r1:
    <<: *pepper
    entrypoint: ["pepper-bridge"]
    command: ["--robot-url", "tcp://virtual-pepper-r1:9559", "--robot", "r1",
              "--zenoh-config", "/etc/pepper-pomdp/zenoh.json5"]
    volumes:
      - ../zenoh/bridge-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    depends_on:
      - virtual-pepper-r1
      - pepper-pomdp

  pepper-bridge-r2:
    <<: *pepper
    entrypoint: ["pepper-bridge"]
    command: ["--robot-url", "tcp://virtual-pepper-r2:9559", "--robot", "r2",
              "--zenoh-config", "/etc/pepper-pomdp/zenoh.json5"]
    volumes:
      - ../zenoh/bridge-client.json5:/etc/pepper-pomdp/zenoh.json5:ro
    depends_on:
      - virtual-pepper-r2
      - pepper-pomdp
