# avatarbake — make targets. `make demo` and `make test` work on a fresh machine.
PYTHON    ?= python3.11
VENV      := .venv
BIN       := $(VENV)/bin
PIP       := $(BIN)/python -m pip
DEMO      := examples/demo/avatarbake.toml
JOBS      ?= 2
export PYTHONUNBUFFERED := 1

.PHONY: setup blender-venv chromium test-extras demo test test-fast bench bench-gpu clean capture capture-production help

help:
	@echo "make setup   - create .venv and install avatarbake (editable) with its extras"
	@echo "make demo    - build the demo project ($(DEMO)) into out/demo"
	@echo "make test    - the whole test suite (what CI runs)"
	@echo "make bench   - benchmarks, JSON under bench/results/"
	@echo "make capture - regenerate the bundled demo capture from its seed"
	@echo "make capture-production - the same scene at 512 px, 64 samples (~1.5 h on 2 cores)"
	@echo "make clean   - remove build outputs (out/) and caches"

# The stamp depends on pyproject.toml, so editing dependencies re-installs; otherwise no-op.
$(BIN)/.avatarbake-setup: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e '.[test,report,farm,synth]'
	@touch $@

setup: $(BIN)/.avatarbake-setup

# NVIDIA's gsplat2usd pins its own numpy: it lives in its own venv, used by the .ply test.
.venv-gsplat2usd/.stamp:
	$(PYTHON) -m venv .venv-gsplat2usd
	.venv-gsplat2usd/bin/python -m pip install -q 'gsplat2usd[usd]==0.1.5'
	@touch $@

# Blender (bpy 4.5 LTS) pins numpy<2 and Python 3.11: its own venv, called as a subprocess
# by the synthetic-capture renderer and the DCC import test (the [dcc] extra).
.venv-blender/.stamp:
	$(PYTHON) -m venv .venv-blender
	.venv-blender/bin/python -m pip install -q 'bpy==4.5.*'
	@touch $@

blender-venv: .venv-blender/.stamp

# The report's browser test opens the page in Debian's headless Chromium.
chromium:
	@command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium fonts-dejavu-core)

test-extras: .venv-gsplat2usd/.stamp .venv-blender/.stamp chromium

demo: setup
	$(BIN)/avatarbake -p $(DEMO) build -j $(JOBS)
	@$(BIN)/avatarbake -q -p $(DEMO) report

test: setup test-extras
	$(BIN)/python -m pytest -q tests

test-fast: setup test-extras
	$(BIN)/python -m pytest -q -m "not slow" tests

bench: setup
	@mkdir -p bench/results
	$(BIN)/python bench/bench_engine.py
	$(BIN)/python bench/bench_usd_bake.py
	$(BIN)/python bench/bench_solver.py
	$(BIN)/python bench/bench_raster.py --device cpu --write
	$(BIN)/python bench/bench_farm.py

# On a GPU machine (see README), all of it in one go: simulation (box and dense cube, kernel
# profile, floor), the physics fit, our rasterizer and the peer (gswarp, needs torch), appearance
# training on CUDA, CPU/GPU agreement; then the README's table. BENCH_RESULTS=DIR writes there.
BENCH_RESULTS ?= bench/results
bench-gpu:
	PYTHONPATH=.:$$PYTHONPATH python3 bench/bench_gpu.py --out $(BENCH_RESULTS)
	PYTHONPATH=.:$$PYTHONPATH python3 bench/bench_peer_raster.py --out $(BENCH_RESULTS)
	BENCH_RESULTS=$(BENCH_RESULTS) PYTHONPATH=.:$$PYTHONPATH python3 bench/bench_appearance.py --device cuda:0 --ablation
	PYTHONPATH=.:$$PYTHONPATH python3 bench/bench_stress.py --device cuda:0 --scale full --out $(BENCH_RESULTS)
	python3 bench/perf_table.py

# The production capture: the demo's scene at 512 px, 64 samples. About 1.5 h on 2 cores: the
# Newton truth (~53 min, as for the demo capture) and 640 Cycles images at ~3.2 s each
# (bench/render_timing.py). Lands in out/capture-production/synth/capture.
capture-production: setup blender-venv
	$(BIN)/avatarbake -p examples/capture-production build synth
	$(BIN)/avatarbake check-capture out/capture-production/synth/capture

capture: setup blender-venv
	$(BIN)/avatarbake -p examples/synth build synth
	rm -rf examples/demo/capture.new
	cp -r out/synth/synth/capture examples/demo/capture.new
	rm -rf examples/demo/capture && mv examples/demo/capture.new examples/demo/capture
	$(BIN)/avatarbake check-capture examples/demo/capture

clean:
	rm -rf out .pytest_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
