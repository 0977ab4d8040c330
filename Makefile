# One-command entry points; each sets up its own virtual environment on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Python writes its bytecode caches (__pycache__, git-ignored) even where the environment says
# not to: every pytest process and every `rac` a test starts would compile the project and
# rewrite the tests' asserts again (about 6 s a pytest process here).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: demo test test-slow test-browser lint bench clean native test-native

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,fmu,mf4,fit,scale,interop]'
	touch $(STAMP)

NATIVE_STAMP := $(VENV)/.installed-native

$(NATIVE_STAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[dev,fmu,mf4,fit,scale,interop,native]'
	touch $(NATIVE_STAMP)

# The 1 kHz path's modules compiled with mypyc into build/native (rac_native; needs a C
# compiler): used from then on while the sources stay as built, pure Python otherwise.
native: $(NATIVE_STAMP)
	$(BIN)/python -m rac_native.build

# The whole suite again on the native build (RAC_NATIVE=1: fails if it is not in use).
test-native: native
	RAC_NATIVE=1 $(BIN)/python -m pytest -q -n 2 -m "not browser and not realtime"
	RAC_NATIVE=1 $(BIN)/python -m pytest -q -m "realtime and not browser"

# The panel's browser tests (docs/panel.md): the panel-test extra, and Debian's Chromium
# (`apt-get install -y chromium`; Playwright's own browser download is not used).
PANEL_STAMP := $(VENV)/.installed-panel

$(PANEL_STAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[dev,panel-test]'
	touch $(PANEL_STAMP)

test-browser: $(PANEL_STAMP)
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -m browser tests/panel

demo: $(STAMP)
	$(BIN)/rac demo

# Everything but the slow tests (the 60 s soak, the codec equivalence sweep, the long HIL and
# identification runs): 81-83 s here at load 1.5-1.8 on 2 cores (897 + 11 tests passed; about
# 126 s of CPU), 100 s at load 2.6-3.4, 180-225 s at 5-7 (`time make test`, 2026-12-18).
# Two pytest workers for what runs in virtual time, then the wall-clock tests alone (a
# realtime test beside another worker would only judge a machine it had half of).
test: $(STAMP)
	$(BIN)/ruff check .
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -n 2 --dist worksteal -m "not slow and not browser and not realtime"
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -m "realtime and not slow and not browser"

# The slow tests alone (CI runs both).
test-slow: $(STAMP)
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -n 2 -m "slow and not browser and not realtime"
	RAC_NATIVE=0 $(BIN)/python -m pytest -q -m "slow and realtime and not browser"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
