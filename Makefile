# WIZARD — entry points. Every target sets itself up first (`make setup` is idempotent).
SHELL := /bin/bash
VENV  := .venv
PY    := $(VENV)/bin/python
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export TOKENIZERS_PARALLELISM := false
export HF_HUB_OFFLINE := 1

.PHONY: setup lock lint test test-dag test-fast smoke doctor bench rank-scaling heldout-spatial heldout-object heldout-goal heldout-10 heldout-tasks paper-check paper-table closed-loop warmstart data-efficiency sweep ablations clean

setup:
	@bash scripts/setup.sh

lock:  ## re-resolve requirements.lock from pyproject.toml (needs the package registry)
	$(VENV)/bin/uv pip compile pyproject.toml --extra dev --extra ray --python-version 3.12 \
	    --python-platform x86_64-manylinux_2_28 --no-header -o requirements.lock

test: setup  ## lint (ruff, configured in pyproject.toml), then the test suite on all cores (at most 4; a file per worker)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n auto --maxprocesses=4 --dist loadfile

lint: setup
	$(VENV)/bin/ruff check .

test-dag: setup  ## the DVC caching story on the smoke DAG (after `make smoke`)
	$(PY) -m pytest -q -m dag tests/dag

test-fast: setup  ## unit tests without the simulator
	$(PY) -m pytest -q -m "not sim and not slow and not dag"  # -m replaces addopts' "not dag"

doctor: setup
	$(VENV)/bin/wizard doctor

bench: setup
	$(PY) bench/bench_foundation.py
	$(PY) bench/bench_tokenize.py
	$(PY) bench/bench_loader.py
	$(PY) bench/bench_generate.py
	$(PY) bench/bench_rollout.py
	$(PY) bench/bench_demos.py
	$(PY) bench/bench_train.py
	$(PY) bench/bench_serve.py
	$(PY) bench/bench_workers.py

rank-scaling: setup  ## the paper's rank-scaling cost table on the real pi0.5 plan (r = 16 ... 512; bench/results/rank_scaling-*.json)
	$(PY) bench/bench_rank_scaling.py

smoke: setup  ## the smoke DAG, toy sizes (PULL=--pull: restore from the DVC default remote's run cache)
	$(VENV)/bin/wizard pipeline --profile smoke --fold goal $(PULL)

heldout-spatial heldout-object heldout-goal heldout-10 heldout-tasks: heldout-%: setup
	$(VENV)/bin/wizard pipeline --profile default --fold $* $(PULL)

closed-loop: setup  ## the closed-loop check (profile closed-loop: a base on 4x the corpus): DART demos, experts, base, reference rows and expert on official init states
	$(VENV)/bin/wizard closed-loop --profile closed-loop $(PULL)

FOLD ?= tasks
warmstart: setup  ## the paper's warm start on a fold's held-out tasks (after its pipeline; artifacts/report/warmstart/FOLD)
	$(VENV)/bin/wizard pipeline --profile default --fold $(FOLD) --stage warmstart

data-efficiency: setup  ## the meta-network on fractions of a fold's training tasks (after its pipeline; artifacts/report/data-efficiency/FOLD)
	$(VENV)/bin/wizard pipeline --profile default --fold $(FOLD) --stage data_efficiency

GRID ?= sweeps/metanet-loss.yaml
sweep: setup  ## a params grid as queued DVC experiments (GRID=sweeps/<name>.yaml), then `dvc exp show`
	$(VENV)/bin/wizard sweep $(GRID)

ablations: setup  ## the paper's ablations on a built fold as DVC experiments (sweeps/ablations.yaml; artifacts/report/ablations/FOLD)
	$(VENV)/bin/wizard ablations --fold $(FOLD)

paper-check: setup  ## the paper profile's path on the real pi0.5 architecture, random bf16 weights, on this CPU (bench/results/paper_check.json)
	$(VENV)/bin/wizard check-paper

paper-table: setup
	$(VENV)/bin/wizard pipeline --profile default --fold all

clean:  ## every artifact, hidden work folders (.NAME.work, .NAME.train, .tmp) included
	find artifacts -mindepth 1 -maxdepth 1 ! -name README.md -exec rm -rf {} +
	rm -rf .pytest_cache
