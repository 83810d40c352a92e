# Quick start:  make demo   (sets up .venv, runs the main job)
#               make test   (sets up .venv, runs the test suite)
#               make venv TORCH_INDEX=https://download.pytorch.org/whl/cpu   (CPU-only torch, no CUDA wheels)
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# An index to take torch from (empty: pip's configured index), e.g. https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=

.PHONY: venv demo test wheel-check floors-check lint docs screenshots bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	# torch first, exactly this version. From the public index this is the CUDA build (several GB with its
	# nvidia wheels); TORCH_INDEX=https://download.pytorch.org/whl/cpu takes the CPU-only build from there
	# (one retry and a 30 s timeout, so an index that cannot be reached fails within a minute instead of hanging).
	$(PY) -m pip install torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX) --retries 1 --timeout 30)
	$(PY) -m pip install -e ".[dev,docs]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m sb3_driqn.demo

test: $(STAMP)
	$(PY) -m pytest -n 2 -q

# The wheel as a user gets it: built from this checkout, installed with its dependencies in a fresh venv, and the
# CLI and the shipped models used from a folder outside the repository (so nothing resolves to the checkout).
WHEEL_CHECK := build/wheel-check
wheel-check: $(STAMP)
	rm -rf $(WHEEL_CHECK)
	$(PY) -m build --no-isolation --wheel --outdir $(WHEEL_CHECK)/dist .
	$(PYTHON) -m venv $(WHEEL_CHECK)/venv
	$(WHEEL_CHECK)/venv/bin/python -m pip install --quiet --upgrade pip
	$(WHEEL_CHECK)/venv/bin/python -m pip install --quiet torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX) --retries 1 --timeout 30)
	$(WHEEL_CHECK)/venv/bin/python -m pip install --quiet $(WHEEL_CHECK)/dist/*.whl
	venv=$$(cd $(WHEEL_CHECK)/venv && pwd) && outside=$$(mktemp -d) && cd $$outside && \
		$$venv/bin/python -c "import sb3_driqn, usv_nav; assert all(m.__file__.startswith('$$venv/') for m in (sb3_driqn, usv_nav)), (sb3_driqn.__file__, usv_nav.__file__)" && \
		$$venv/bin/sb3-driqn evaluate --pretrained iqn --eval-scenarios 2 --strategy greedy --no-progress && \
		$$venv/bin/sb3-driqn train --algo iqn --env CartPole-v1 --timesteps 512 --hyperparams learning_starts:256 --output $$outside/run && \
		test -f $$outside/run/model.zip && rm -rf $$outside
	@echo "wheel-check: the wheel installs in a fresh venv and its CLI runs outside the repository"

# The lowest supported versions: a second venv with the floors of pyproject.toml installed exactly (.ci/floors.txt;
# torch is the CI machine's 2.13.0, see that file) runs a fast subset of the suite: the API, save/load, the buffers,
# the QP, the environment checks and a few hundred training steps.
FLOORS := build/floors-venv
FLOORS_TESTS := tests/iqn/test_iqn_save_load.py tests/iqn/test_iqn_loss.py tests/iqn/test_iqn_policies.py \
	tests/iqn/test_iqn_run.py tests/iqn/test_iqn_argument_errors.py tests/driqn/test_driqn.py tests/driqn/test_dro_step.py \
	tests/common/test_qp.py tests/common/test_buffers.py tests/common/test_grouped_dict_buffer.py \
	tests/common/test_bootstrap_targets.py tests/envs/test_conformance.py tests/envs/test_env.py \
	tests/envs/test_noise_env.py tests/test_determinism.py tests/peer/test_peer_save_load.py
floors-check:
	rm -rf $(FLOORS)
	$(PYTHON) -m venv $(FLOORS)
	$(FLOORS)/bin/python -m pip install --quiet --upgrade pip
	$(FLOORS)/bin/python -m pip install --quiet torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX) --retries 1 --timeout 30)
	$(FLOORS)/bin/python -m pip install --quiet -r .ci/floors.txt pytest pytest-xdist hypothesis tensorboard
	PYTHONPATH=$(CURDIR):$(CURDIR)/envs $(FLOORS)/bin/python -m pytest -n 2 -q -p no:cacheprovider $(FLOORS_TESTS)
	@echo "floors-check: the subset passes at the floors of pyproject.toml"

lint: $(STAMP)
	$(VENV)/bin/ruff check sb3_driqn envs tests benchmarks examples

docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict

# PNGs of the home, getting-started and results pages (desktop and phone widths) in site/screenshots, taken with
# headless Chromium (Debian/Ubuntu: apt-get install chromium)
screenshots: docs
	$(PY) docs/take_screenshots.py site --output site/screenshots

bench: $(STAMP)
	$(PY) benchmarks/bench_env.py

clean:
	rm -rf $(VENV) build *.egg-info site
