# Two commands do all the set-up: `make benchmark` and `make test` each create or update .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: install lint test test-fast test-kernels benchmark clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test]"
	# compile Numba's control kernels now (about 30 s), not in the first episode
	$(BIN)/python -m tldr_gym.evaluation.warmup || echo "warning: the control kernels were not compiled ahead; the first episode compiles them"
	touch $(STAMP)

install: $(STAMP)

CODE := tldr_gym tests benchmarks scripts

# ruff (lint and format), mypy and the layer contract (.importlinter), then the tests: `make test` is what CI runs
lint: $(STAMP)
	$(BIN)/ruff check $(CODE)
	$(BIN)/ruff format --check $(CODE)
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

test: lint
	$(BIN)/python -m pytest -n 2 tests
	$(MAKE) test-kernels

# The numeric-equivalence tests (-m numeric) again under other CPU kernels than this machine's
# pick: torch's ATen without SIMD, and OpenBLAS's Haswell (AVX2) and Prescott (SSE3) cores. Each
# run first prints the kernels in use (OpenBLAS's name for its Prescott core may read Katmai).
KERNELS := ATEN_CPU_CAPABILITY=default OPENBLAS_CORETYPE=Haswell OPENBLAS_CORETYPE=Prescott
test-kernels: $(STAMP)
	@for k in $(KERNELS); do \
		echo "== $$k"; \
		env $$k OPENBLAS_VERBOSE=2 $(BIN)/python -c "import numpy, torch; print('torch', torch.backends.cpu.get_cpu_capability())" || exit 1; \
		env $$k $(BIN)/python -m pytest -n 2 -q -m numeric tests || exit 1; \
	done

test-fast: lint
	$(BIN)/python -m pytest -n 2 -m "not slow" tests

# The main job: env speed, meta-learner speed, then the control suite (meta-trains or reuses
# checkpoints under runs/benchmark, evaluates every method on every env and split).
benchmark: $(STAMP)
	$(BIN)/python benchmarks/env_speed.py --out runs/benchmark
	$(BIN)/python benchmarks/meta_speed.py --out runs/benchmark/meta_speed.json
	$(BIN)/tldr-gym benchmark --out runs/benchmark

clean:
	rm -rf $(VENV) build *.egg-info
