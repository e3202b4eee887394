# The README's two commands are `make demo` and `make test`; each sets itself up on a fresh
# machine (MuJoCo and the model files come from PyPI wheels; nothing else is downloaded).

CARGO ?= cargo
PYTHON ?= python3
REF_VENV := .venv-reference
REF_PY := $(REF_VENV)/bin/python
# rerun-sdk of the rerun crate's version, to read recordings back in the tests.
RRD_VENV := .venv-rrd
RRD_PY := $(RRD_VENV)/bin/python
FIXTURES := tests/fixtures/parity/hopper.json.gz

.PHONY: all deps build demo test lint fmt parity fixtures reference-venv rrd-venv minari-check bench bench-env clean

all: build

## deps: download MuJoCo 3.17.0 (library + headers) and the task model files into deps/
deps:
	@bash scripts/fetch-deps.sh

## build: the lmbope binary (dev profile; dependencies optimised)
build: deps
	$(CARGO) build --workspace

## demo: the main job on a small embedded default: experiments/demo.toml -> runs/demo/report.rrd
demo: build
	$(CARGO) run -q -p lmbope-cli -- experiment run experiments/demo.toml --out runs/demo
	$(CARGO) run -q -p lmbope-cli -- experiment report runs/demo

## test: every test (parity fixtures are recorded first if they are missing)
test: deps $(FIXTURES) $(RRD_PY)
	$(CARGO) fmt --all --check
	$(CARGO) test --workspace --doc
	HDF5_USE_FILE_LOCKING=FALSE LMBOPE_RRD_PYTHON=$(abspath $(RRD_PY)) $(CARGO) test --workspace --all-targets

## rrd-venv: rerun-sdk 0.36.3 (the rerun crate's version) for the recording read-back test, and
## playwright (its driver only: the browser is Debian's chromium) for the web viewer test
rrd-venv: $(RRD_PY)
$(RRD_PY):
	$(PYTHON) -m venv $(RRD_VENV)
	$(RRD_PY) -m pip install -q rerun-sdk==0.36.3 playwright==1.66.0

## lint: clippy with warnings as errors
lint: deps
	$(CARGO) clippy --workspace --all-targets -- -D warnings

fmt:
	$(CARGO) fmt --all

## reference-venv: gymnasium + dm_control on MuJoCo 3.17.0, for parity traces and benchmarks
reference-venv: $(REF_PY)
$(REF_PY):
	$(PYTHON) -m venv $(REF_VENV)
	$(REF_PY) -m pip install -q "gymnasium[mujoco]==1.2.3" mujoco==3.17.0 dm-control==1.0.50

## fixtures: record the parity traces from the reference simulators (committed; rerun on demand)
fixtures: $(REF_PY)
	$(REF_PY) scripts/parity_traces.py record --out tests/fixtures/parity --seed 0
$(FIXTURES):
	$(MAKE) fixtures

## parity: replay fresh reference traces (other seeds than the fixtures) through the binary
parity: build $(REF_PY)
	$(REF_PY) scripts/parity_traces.py check --bin target/debug/lmbope --seed $${SEED:-777}

## minari-check: a dataset we write loads in Python's minari with identical arrays (throwaway venv)
minari-check: build
	@d=$$(mktemp -d) && $(PYTHON) -m venv $$d/venv && $$d/venv/bin/pip install -q "minari[hdf5]==0.5.4" pillow && \
	  $$d/venv/bin/python scripts/minari_roundtrip.py --bin target/debug/lmbope \
	    --source $${SOURCE:-../shared/data/hopper/medium.hdf5}; rc=$$?; rm -rf $$d; exit $$rc

## bench-env: env steps/s of lmbope and of gymnasium / dm_control, same machine, same way
bench-env: deps $(REF_PY)
	$(CARGO) build --release -p lmbope-cli
	./target/release/lmbope bench env --json
	$(REF_PY) scripts/bench_reference_env.py

bench: bench-env

clean:
	$(CARGO) clean
