# Reference reproduction of S. Gu's thesis (2019). Build: docker build -t thesis-repro .
# Installs exactly what `make` installs, from the same files (requirements/*.txt, pyproject.toml),
# by running the Makefile's own install target.
FROM python:3.11.7-slim-bookworm

# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends make libegl1 libgl1 libglib2.0-0 git \
    && rm -rf /var/lib/apt/lists/*

ENV MUJOCO_GL=egl \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu \
    RAY_USAGE_STATS_ENABLED=0 \
    PATH=/repo/.venv/bin:$PATH

WORKDIR /repo
COPY . .
RUN make PY=python3.11 .venv/.installed

CMD ["python", "papers/tdm_iclr18/train.py", "--help"]
