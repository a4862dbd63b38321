# Two commands set everything up on a fresh machine:  make demo   and   make test
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-$(shell cat requirements.lock pyproject.toml | md5sum | cut -c1-8)
export MUJOCO_GL ?= egl

.PHONY: install sysdeps demo play demo-optimize demo-swimmer test test-slow lint bench clean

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

# Small default: train a small swimmer policy end to end (4 trials x 2 segments, 2x64 network),
# then evaluate it on 8 held-out rollouts with a goal jump and write their video -> runs/demo/.
# The evaluation's programs run briefly, so it compiles at LLVM level 0 (143 s -> 122 s cold;
# the training's 80 steps would run 3x slower that way).
# The swimmer, because its outer step compiles in half the biped's time;
# `make demo DEMO_EXPERIMENT=biped` trains the biped the same way.
DEMO_EXPERIMENT ?= swimmer
demo: install
	$(VENV)/bin/cio-train experiment=$(DEMO_EXPERIMENT) n_trials=4 n_branches=1 outer_iterations=80 outer.warmup=50 \
	  outer.fit_warmup=10 policy.hidden=64 policy.layers=2 regression.epochs=5 imitation.epochs=0 \
	  checkpoint_every=20 hydra.run.dir=runs/demo/train
	XLA_FLAGS="$$XLA_FLAGS --xla_backend_optimization_level=0" \
	  $(VENV)/bin/cio-eval checkpoint=runs/demo/train/checkpoint.msgpack n_rollouts=8 n_reference=2 \
	  reference_iterations=150 curve_checkpoints=3 training_tasks=false hydra.run.dir=runs/demo/eval

# The demo policy steered along a scripted random walk of goals, headless: runs/demo/play/
# (play.json, play.mp4). With a display, `.venv/bin/cio-play checkpoint=runs/demo/train/checkpoint.msgpack`
# opens the viewer instead. PLAY_MODE=mujoco runs MuJoCo's hard physics.
PLAY_MODE ?= soft
play: install
	$(VENV)/bin/cio-play checkpoint=runs/demo/train/checkpoint.msgpack goals=docs/goals/random_walk.yaml \
	  execution.mode=$(PLAY_MODE) hydra.run.dir=runs/demo/play

# Trajectory optimisation only: 4 biped tasks, video into runs/demo-optimize/.
demo-optimize: install
	$(VENV)/bin/cio-optimize experiment=biped n_tasks=4 hydra.run.dir=runs/demo-optimize

demo-swimmer: install
	$(VENV)/bin/cio-optimize experiment=swimmer n_tasks=4 hydra.run.dir=runs/demo-swimmer

# two pytest workers, one per core, each test file on one worker (its module fixtures compile once),
# the longest files first (tests/conftest.py: COLD_SECONDS)
PYTEST_WORKERS ?= 2
test: install
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

test-slow: install
	$(PY) -m pytest -q -m slow -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

lint: install
	$(VENV)/bin/ruff check .

bench: install
	$(PY) benchmarks/bench_iteration.py

clean:
	rm -rf $(VENV) runs outputs .pytest_cache
