# One image for every service of docker-compose.yml: the zenoh router (`cosim router`), the coordinator and
# each federate (`cosim federate NAME ...`). zenoh-python brings its own router mode, so no zenohd is needed.
#   docker build -t cosim .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1

WORKDIR /opt/cosim
COPY pyproject.toml README.md ./
COPY federates ./federates
COPY grid ./grid
COPY dac ./dac
# EXTRAS: pip extras for models from other tools, e.g. "[fmu,helics]" (cosim compose sets it when a scenario
# has kind: fmu or kind: helics federates)
ARG EXTRAS=""
RUN pip install ".${EXTRAS}" && cosim kinds

# Scenarios are mounted at /scenarios, outputs go to the /runs volume (see docker-compose.yml).
WORKDIR /runs
EXPOSE 7447
CMD ["cosim", "--help"]
