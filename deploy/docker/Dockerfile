# syntax=docker/dockerfile:1
#
# pepper-pomdp: the dialogue service (default), the NAOqi bridge and a zenoh router in one image.
#
# Build from the repository root (compose.yaml does this):
#   docker build -f deploy/docker/Dockerfile -t pepper-pomdp .
# Run the service:
#   docker run --rm -v "$PWD/deploy/zenoh/service-client.json5:/etc/pepper-pomdp/zenoh.json5:ro" \
#     pepper-pomdp serve --zenoh-config /etc/pepper-pomdp/zenoh.json5
# Run the bridge (same image, another command):
#   docker run --rm -v "$PWD/deploy/zenoh/bridge-client.json5:/etc/pepper-pomdp/zenoh.json5:ro" \
#     --entrypoint pepper-bridge pepper-pomdp --robot-url tcp://ROBOT:9559 --robot r1 \
#     --zenoh-config /etc/pepper-pomdp/zenoh.json5
# Run a zenoh router (a shipped configuration by name; router.json5 listens on every
# interface of the container):
#   docker run --rm -p 127.0.0.1:7447:7447 pepper-pomdp router --config plain
#
# Health: the process's watchdog loop (service/runtime/sdnotify.py: watchdog_loop) touches
# $PEPPER_HEARTBEAT_FILE every few seconds, next to its systemd pings; the
# HEALTHCHECK reports unhealthy when that file is missing or older than 30 s,
# i.e. when the process is gone or its event loop is stuck. It is the same
# signal as systemd's WatchdogSec, and opens no zenoh session of its own.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# --- builder: everything needed to build wheels, and the venv they go into ---
FROM ${PYTHON_IMAGE} AS builder

# A compiler only for dependencies without a wheel for this platform
# (on x86_64 and aarch64 every dependency ships one). Versions come from the
# pinned base image's Debian release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

RUN python -m venv /opt/pepper-pomdp/venv

WORKDIR /src
COPY pyproject.toml README.md ./
COPY service ./service
COPY schemas ./schemas
COPY bridge_naoqi ./bridge_naoqi
# The zenoh and example configurations, installed with the package (pepper-pomdp router --config acl).
COPY deploy ./deploy
# The [robot] extra brings qi (libqi) for the bridge, [view] aiohttp for the live view.
RUN /opt/pepper-pomdp/venv/bin/pip install --no-cache-dir '.[robot,view]' \
    && /opt/pepper-pomdp/venv/bin/pepper-pomdp --help >/dev/null

# --- final: the venv on a clean base, no compiler, not root ---
FROM ${PYTHON_IMAGE}

LABEL org.opencontainers.image.title="pepper-pomdp" \
      org.opencontainers.image.description="Multimodal POMDP dialogue manager for the Pepper robot, on zenoh" \
      org.opencontainers.image.licenses="MIT"

RUN groupadd --system --gid 10001 pepper \
    && useradd --system --uid 10001 --gid pepper --home-dir /var/lib/pepper-pomdp \
       --create-home --shell /usr/sbin/nologin pepper

COPY --from=builder /opt/pepper-pomdp/venv /opt/pepper-pomdp/venv

ENV PATH=/opt/pepper-pomdp/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    QI_LOG_LEVEL=error \
    PEPPER_HEARTBEAT_FILE=/tmp/pepper-pomdp.heartbeat

# The numeric id, so that the host and Kubernetes can check it is not root.
USER 10001:10001
WORKDIR /var/lib/pepper-pomdp
VOLUME ["/var/lib/pepper-pomdp"]

HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, sys, time; p = os.environ['PEPPER_HEARTBEAT_FILE']; sys.exit(0 if os.path.exists(p) and time.time() - os.stat(p).st_mtime < 30 else 1)"]

ENTRYPOINT ["pepper-pomdp"]
CMD ["serve"]
