# `make test` is the test command; `make demo` (see README) runs the end-to-end demo.
VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.ssd6d-installed
export PYOPENGL_PLATFORM ?= egl

.PHONY: test demo install check-egl lint bench

test: install check-egl
	$(PY) -m pytest $(PYTEST_ARGS)

# The embedded end-to-end demo: synthesise, train (<= 10 min), detect + refine + verify, evaluate.
demo: install check-egl
	$(PY) -m ssd6d.demo $(DEMO_ARGS)

install: $(STAMP)

# Reinstalls only when pyproject.toml changed since the last install (or the venv is new). One pip run resolves
# torch's pin and the package's dependencies together (the venv's own pip does: no upgrade round first), and
# leaves what is already installed at a fitting version as it is.
$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q torch==2.14.1 torchvision==0.29.1 -e '.[dev,launchers]'
	@touch $@

check-egl: install
	@$(PY) -m ssd6d.render.egl_check

lint: install
	$(PY) -m ruff check ssd6d tests benchmarks

# The LM-O benchmarks read the slice from SSD6D_LMO_DIR (or --lmo-dir): make bench SSD6D_LMO_DIR=../shared/data/lmo
bench: install check-egl
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done
