# Two commands set everything up on a fresh machine:  make demo   and   make test
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-$(shell cat requirements.lock pyproject.toml | md5sum | cut -c1-8)
export MUJOCO_GL ?= egl

.PHONY: install sysdeps demo demo-optimize demo-swimmer test test-slow bench clean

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

# Small default: train a small biped policy end to end (4 segments, 2x64 network), then
# evaluate it on 4 held-out rollouts with a goal jump and write their video -> runs/demo/.
demo: install
	$(VENV)/bin/cio-train experiment=biped n_trials=2 n_branches=1 outer_iterations=60 outer.warmup=40 \
	  policy.hidden=64 policy.layers=2 checkpoint_every=20 continuation.ramp_iterations=60 \
	  hydra.run.dir=runs/demo/train
	$(VENV)/bin/cio-eval checkpoint=runs/demo/train/checkpoint.pkl n_rollouts=4 n_reference=2 \
	  reference_iterations=100 curve_checkpoints=3 hydra.run.dir=runs/demo/eval

# Trajectory optimisation only: 4 biped tasks, video into runs/demo-optimize/.
demo-optimize: install
	$(VENV)/bin/cio-optimize experiment=biped n_tasks=4 hydra.run.dir=runs/demo-optimize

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
