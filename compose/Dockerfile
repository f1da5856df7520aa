# One image for the relay, the slave and the master: `teleop` is the entrypoint, the service's
# command picks the process (relay | slave | master | report ...).
#
# Build context: this directory (compose/).  The project is installed from the wheels in
# compose/.wheels, which compose/setup.sh fills on the host (`pip wheel` of the project plus
# `pip download` of its dependencies):
#
#   here (no image registry, no network in the build):
#     docker build --build-arg BASE=teleop-base:bookworm --build-arg OFFLINE=1 -t teleop-aflc:local compose
#   an ordinary machine (python:3.11-slim from Docker Hub; dependencies missing from .wheels
#   come from PyPI; .wheels needs only the project's own wheel, `pip wheel --no-deps -w compose/.wheels .`):
#     docker build -t teleop-aflc:local compose
#
# docker-compose passes these arguments from TELEOP_BASE and TELEOP_OFFLINE (compose/docker-compose.yml).
ARG BASE=python:3.11-slim
FROM ${BASE}

# 1: install from the wheels only (--no-index); 0: the wheels first, then PyPI for what is missing
ARG OFFLINE=0
# the source hash computed by setup.sh, to tell a stale image from a current one
ARG SOURCE=unknown
LABEL org.opencontainers.image.title="teleop-aflc" teleop.source="${SOURCE}"

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/opt/teleop/numba-cache \
    PATH=/opt/teleop/bin:$PATH

COPY .wheels /tmp/wheels
RUN python3 -m venv /opt/teleop \
    && if [ "$OFFLINE" = 1 ]; then index="--no-index"; else index=""; fi \
    && /opt/teleop/bin/pip install $index --find-links /tmp/wheels teleop-aflc \
    && rm -rf /tmp/wheels \
    && /opt/teleop/bin/teleop --help >/dev/null \
    && /opt/teleop/bin/python -c "import master_node.node, slave_node.node" \
    && chmod -R a+rwX /opt/teleop/numba-cache
# The compiled kernels are cached in the image (the import above compiles them once), so a container
# does not compile at its start; the cache stays writable for a user other than root.

WORKDIR /runs
ENTRYPOINT ["teleop"]
CMD ["--help"]
