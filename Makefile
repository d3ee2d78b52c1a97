# Two entry points: `make demo` and `make test`. Each builds the virtual environment it needs.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test venv bench stress compile-check clean

$(STAMP): pyproject.toml requirements-cpu.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The CPU build of torch first, pinned, so that nothing below can pull a CUDA build.
	$(PY) -m pip install -q -r requirements-cpu.txt
	$(PY) -m pip install -q -c requirements-cpu.txt -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m torch_hdao.demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m torch_hdao.bench --out out/bench

stress: $(STAMP)
	$(PY) -m torch_hdao.stress --out out/stress

# The kernels' compile checks (sm_90, no GPU) under another Triton, by default the device's.
TRITON ?= 3.6.0
compile-check: $(STAMP)
	PYTHON=$(PY) bash scripts/compile_with_triton.sh $(TRITON)

clean:
	rm -rf $(VENV) out .pytest_cache
