# Reference reproduction of S. Gu's thesis (2019). Build: docker build -t thesis-repro .
# Run: docker run --rm -v "$PWD/runs:/repo/runs" thesis-repro python papers/tdm_iclr18/train.py
# `make docker-check` builds and runs it end to end (docker/check.sh; podman where there is no Docker).
#
# The image installs the runtime pins exactly as `make` does, from the same files (requirements/base.txt,
# pyproject.toml), by running the Makefile's own target `image-install`: the pins of `make` without the
# test and lint pins of requirements/test.txt (the image runs training; `make verify` in it adds them).
#
# BASE: any Debian-based image with Python 3.11 as python3.11; the official slim image by default, or
# localhost/bookworm-py:base made from Debian's packages by docker/bootstrap-base.sh.
ARG BASE=python:3.11.7-slim-bookworm
FROM ${BASE}

# System packages (docker/apt-packages.txt, the list docker/bootstrap-base.sh also installs). apt runs
# only for the ones the base lacks, so a base that has them all builds without apt or Debian's mirror.
COPY docker/apt-packages.txt /tmp/apt-packages.txt
# hadolint ignore=DL3008,SC2086
RUN set -e; missing=""; \
    for p in $(sed 's/#.*//' /tmp/apt-packages.txt); do \
        [ "$(dpkg-query -W -f='${db:Status-Status}' "$p" 2>/dev/null)" = installed ] || missing="$missing $p"; \
    done; \
    if [ -z "$missing" ]; then \
        echo "apt: every package is in the base"; \
    else \
        echo "apt: installing$missing"; \
        apt-get update; \
        apt-get install -y --no-install-recommends $missing; \
        rm -rf /var/lib/apt/lists/*; \
    fi; \
    rm /tmp/apt-packages.txt

ENV MUJOCO_GL=egl \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    RAY_USAGE_STATS_ENABLED=0 \
    PATH=/repo/.venv/bin:$PATH

# The build machine's pip settings, for the install step only (none by default; docker/check.sh passes
# the host's). Build arguments are not in the image's environment.
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_FIND_LINKS
ARG PIP_TRUSTED_HOST
ARG PIP_CERT
ARG PIP_CONSTRAINT
ARG PIP_DEFAULT_TIMEOUT
ARG PY=python3.11

WORKDIR /repo
# What the install and the runs need (not a checkout's .venv, runs/ or caches); the tests after the
# install, so that changing them does not reinstall.
COPY Makefile pyproject.toml ./
COPY requirements requirements
COPY common common
COPY papers papers
RUN make PY="${PY}" image-install
COPY verify verify

# Last, so that a new commit does not rebuild the layers above.
ARG GIT_COMMIT=unknown
LABEL org.opencontainers.image.title="thesis-repro" \
      org.opencontainers.image.revision="${GIT_COMMIT}"
CMD ["python", "papers/tdm_iclr18/train.py", "--help"]
