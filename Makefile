# Set-up and everyday commands. Only python3 is needed on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
TSTAMP := $(VENV)/.installed-test
OUT    ?= out

.PHONY: demo test test-all bench lint clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet -e .
	touch $@

$(TSTAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@ $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/chainwatch demo --out $(OUT)

# the everyday suite (and the doctests of src/): everything but the campaign-scale slow lane
test: $(TSTAMP)
	$(PY) -m ruff check src tests benchmarks
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
		$(PY) -m pytest -q -n auto --dist loadgroup -m "not slow"

# everything, the slow lane (tests marked slow: campaign-scale runs) included
test-all: $(TSTAMP)
	$(PY) -m ruff check src tests benchmarks
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
		$(PY) -m pytest -q -n auto --dist loadgroup

bench: $(TSTAMP)
	$(PY) benchmarks/run.py

lint: $(TSTAMP)
	$(PY) -m ruff check src tests benchmarks

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache build src/*.egg-info
