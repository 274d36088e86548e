# One-command set-up: every target creates .venv from the pins in requirements/ when missing.
PY      := python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYTHONHASHSEED := 0

.PHONY: demo verify bench lint clean

$(STAMP): requirements/base.txt requirements/test.txt pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip==26.3
	$(BIN)/pip install --quiet -r requirements/base.txt -r requirements/test.txt
	$(BIN)/pip install --quiet --no-deps -e .
	touch $(STAMP)

## demo: the main job on its embedded default (TDM on the 7-DoF reacher, local budget, seed 0)
demo: $(STAMP)
	$(BIN)/python papers/tdm_iclr18/train.py

## verify: the whole test suite, then its pins and learning tests again under XLA's SSE4.2 code (another
## CPU's rounding: a pin or margin that holds on one CPU model only fails here). This is what .ci/run runs.
## Both passes run on two pytest-xdist workers, each on a core of its own with the processes it starts; the
## tests that must share a worker (a local Ray instance, a module's compiled code and fixtures) are grouped
## by verify/conftest.py. `make verify XDIST=` runs them in one process.
XDIST ?= -n 2 --dist loadgroup --no-loadscope-reorder
verify: $(STAMP)
	$(BIN)/python -m pytest $(XDIST) verify
	VERIFY_ISA=SSE4_2 $(BIN)/python -m pytest $(XDIST) verify -m portable

## bench: speed of the training loop, the updates and the tasks against raw mj_step and matmul rates
bench: $(STAMP)
	$(BIN)/python -m verify.bench

## lint: ruff on the code, hadolint on the Dockerfile
lint: $(STAMP)
	$(BIN)/ruff check common papers verify
	$(BIN)/hadolint Dockerfile

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info

## image-install: the Docker image's install (Dockerfile): the runtime pins of requirements/base.txt and the
## package, as $(STAMP) installs them, without the test and lint pins of requirements/test.txt (on the public
## index its torch pin is the CUDA build, gigabytes the training never imports)
.PHONY: image-install docker-check
image-install: $(VENV)/.installed-base
$(VENV)/.installed-base: requirements/base.txt pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip==26.3
	$(BIN)/pip install --quiet -r requirements/base.txt
	$(BIN)/pip install --quiet --no-deps -e .
	touch $@

## docker-check: build the image (docker, else podman; on a base made from Debian's packages when the official
## image cannot be pulled), run train.py --help, a smoke TDM run into runs-docker/ and an EGL render in it (issue 21)
docker-check:
	docker/check.sh
