# ibrush: the README's two commands are `make demo` and `make test`.
# Each installs what is missing (Debian packages, .venv, npm packages), then does its job.
SHELL := /bin/bash
PY    := .venv/bin/python
PIP   := .venv/bin/pip
STAMP := .venv/.ibrush-installed
BLENDER_VENV  := .venv-blender
BLENDER_STAMP := $(BLENDER_VENV)/.ibrush-installed
WEB   := ibrush/web
APT_PACKAGES := libllvm19 chromium fonts-dejavu-core

.PHONY: all setup blender system-packages demo test test-fast bench study clean

all: demo

# --- installation ---------------------------------------------------------
system-packages:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "Installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" != 0 ]; then echo "error: need root to apt-get install$$missing" >&2; exit 1; fi; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv .venv
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e ".[dev]"
	@touch $(STAMP)

$(WEB)/node_modules/.package-lock.json: $(WEB)/package.json $(WEB)/package-lock.json
	cd $(WEB) && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

# Blender as a Python module (bpy 4.5 LTS, ~370 MB): its own venv, as it needs numpy < 2
$(BLENDER_STAMP): requirements-blender.txt
	@test -x $(BLENDER_VENV)/bin/python || python3 -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/pip install -q --upgrade pip
	$(BLENDER_VENV)/bin/pip install -q -r requirements-blender.txt
	@touch $@

blender: $(BLENDER_STAMP)

setup: system-packages $(STAMP) $(WEB)/node_modules/.package-lock.json $(BLENDER_STAMP)

# --- jobs ----------------------------------------------------------------
demo: setup
	$(PY) -m ibrush demo

# the suite on TEST_WORKERS pytest-xdist workers, one test file per worker at a time (a file's module
# fixtures, servers and browsers stay in one process): 2 cores ran it in 7.7 min, one worker in ~14
TEST_WORKERS ?= 2
test: setup
	$(PY) -m pytest -q -ra --durations=30 -n $(TEST_WORKERS) --dist loadfile

test-fast: setup
	$(PY) -m pytest -q -ra -m "not slow and not browser"

bench: setup
	$(PY) -m validation.bench

study: setup
	$(PY) -m validation.study

clean:
	rm -rf out results .pytest_cache
