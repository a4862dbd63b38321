# Two commands set everything up on a fresh machine:  make demo   and   make test
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-$(shell cat requirements.lock pyproject.toml | md5sum | cut -c1-8)
export MUJOCO_GL ?= egl

.PHONY: install sysdeps demo demo-swimmer test test-slow bench clean

# Offscreen rendering needs EGL (Mesa): install the Debian packages if the library is missing.
sysdeps:
	@if ! ldconfig -p | grep -q 'libEGL.so.1'; then \
	  echo "installing EGL/Mesa for offscreen rendering"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1 libgles2 >/dev/null; \
	fi

$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.lock
	$(PY) -m pip install -q --no-deps -e .
	@rm -f $(VENV)/.installed-*
	@touch $(STAMP)

install: sysdeps $(STAMP)

# Small default: 4 biped tasks, video into runs/demo/.
demo: install
	$(VENV)/bin/cio-optimize experiment=biped n_tasks=4 hydra.run.dir=runs/demo

demo-swimmer: install
	$(VENV)/bin/cio-optimize experiment=swimmer n_tasks=4 hydra.run.dir=runs/demo-swimmer

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m slow

bench: install
	$(PY) benchmarks/bench_iteration.py

clean:
	rm -rf $(VENV) runs outputs .pytest_cache
