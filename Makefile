# One-command entry points; each sets up its own virtual environment on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow lint bench clean native test-native

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,interop]'
	touch $(STAMP)

NATIVE_STAMP := $(VENV)/.installed-native

$(NATIVE_STAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[dev,native]'
	touch $(NATIVE_STAMP)

# The 1 kHz path's modules compiled with mypyc into build/native (rac_native; needs a C
# compiler): used from then on while the sources stay as built, pure Python otherwise.
native: $(NATIVE_STAMP)
	$(BIN)/python -m rac_native.build

# The whole suite again on the native build (RAC_NATIVE=1: fails if it is not in use).
test-native: native
	RAC_NATIVE=1 $(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/rac demo

# Everything but the slow tests (the 60 s soak, the codec equivalence sweep): under 2 minutes.
test: $(STAMP)
	$(BIN)/ruff check .
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -m "not slow"

# The slow tests alone (CI runs both).
test-slow: $(STAMP)
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
