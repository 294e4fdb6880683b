# streetnavd runtime image: slim, non-root, runtime dependencies only (no compilers, no apt packages:
# the wheels of numpy, OpenCV headless and lxml bundle their libraries; libstdc++ and zlib are in
# the base image). The console script is /opt/streetnavd/bin/streetnavd, as in the systemd unit.
#
#   docker build -t streetnavd .
#   docker run --rm streetnavd                       # the built-in closed-loop simulation
#   docker run ... streetnavd run --config /etc/streetnavd/sitl.yaml   # the daemon (docker-compose.yml)
#
# HEALTHCHECK: `streetnavd run` rewrites $STREETNAVD_HEALTH_FILE every second from its main loop;
# a stale file means a wedged daemon. Commands that are not the daemon write none and count as healthy.

FROM python:3.11-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY streetnavd ./streetnavd
RUN python -m venv /opt/streetnavd \
    && /opt/streetnavd/bin/pip install . \
    && /opt/streetnavd/bin/streetnavd --version

FROM python:3.11-slim-bookworm
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/streetnavd/bin:$PATH \
    STREETNAVD_CACHE=/var/cache/streetnavd \
    STREETNAVD_HEALTH_FILE=/tmp/streetnavd.health
COPY --from=build /opt/streetnavd /opt/streetnavd
COPY config/*.yaml /etc/streetnavd/
RUN groupadd --system --gid 10001 streetnavd \
    && useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /var/lib/streetnavd \
        --shell /usr/sbin/nologin streetnavd \
    && install -d -o 10001 -g 10001 -m 0750 /var/lib/streetnavd /var/log/streetnavd /var/cache/streetnavd
USER 10001:10001
WORKDIR /var/lib/streetnavd
VOLUME ["/var/lib/streetnavd", "/var/log/streetnavd", "/var/cache/streetnavd"]
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-m", "streetnavd.onboard.sdnotify", "health", "/tmp/streetnavd.health", "10"]
ENTRYPOINT ["streetnavd"]
CMD ["sim"]
