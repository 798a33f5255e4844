# Every target sets up .venv first (system packages, python3 -m venv, pip install -e .[dev]).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# One BLAS thread: the control loop owns the other core, and benchmarks compare on one.
export OPENBLAS_NUM_THREADS := 1
export OMP_NUM_THREADS := 1

.PHONY: venv run demo test bench lint clean

$(VENV)/.installed: pyproject.toml
	.ci/system-packages
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

venv: $(VENV)/.installed

# The main job: the service on mock drivers (a mock wearer walks up to stairs and climbs them).
run: venv
	mkdir -p out
	$(VENV)/bin/exo-service run --config config/mock.toml --summary-json out/summary.json --can-log out/can.log \
		--record out/run.mcap

# Perception and gait on their own: synthetic frames, the shared real clouds, plans and plots.
demo: venv
	mkdir -p out/demo
	$(VENV)/bin/exo-stairs synth out/demo/ascending.png --pitch 40 > out/demo/truth.jsonl
	$(VENV)/bin/exo-stairs synth out/demo/descending.png --direction descending --rise-mm 170 --run-mm 260 --pitch 48 >> out/demo/truth.jsonl
	$(VENV)/bin/exo-stairs synth out/demo/ramp.png --kind ramp --pitch 40 >> out/demo/truth.jsonl
	cat out/demo/truth.jsonl
	$(VENV)/bin/exo-stairs measure --pitch 40 --plot out/demo/ascending-plot.png out/demo/ascending.png out/demo/ramp.png
	$(VENV)/bin/exo-stairs measure --pitch 48 --plot out/demo/descending-plot.png out/demo/descending.png
	$(VENV)/bin/exo-stairs measure --units mm --up +y --plot out/demo/real.png ../shared/data/real/*.mat
	$(VENV)/bin/exo-stairs gait --rise-mm 150 --run-mm 280 --steps 2 --plot out/demo/gait-up.png
	$(VENV)/bin/exo-stairs gait --rise-mm 170 --run-mm 260 --steps 2 --direction descending --plot out/demo/gait-down.png

test: venv
	$(PY) -m pytest -q

bench: venv
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	$(PY) benchmarks/bench_perception.py
	$(PY) benchmarks/bench_harsh.py
	$(PY) benchmarks/bench_cli.py
	$(PY) benchmarks/fuzz_perception.py
	$(PY) benchmarks/bench_gait.py
	$(PY) benchmarks/bench_service.py
	$(PY) benchmarks/bench_record.py
	$(PY) benchmarks/bench_faults.py matrix --repeat 3
	$(PY) benchmarks/bench_faults.py soak --minutes 30

lint: venv
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
