# Limber: the two commands are `make demo` and `make test` (see README.md).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
BUILD  := build

.PHONY: setup wheel extension cli demo test test-rust test-python bench clean

$(VENV)/.ok: requirements-dev.txt
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Limber needs Python 3.11 (bpy 5.0 is built for it); set PYTHON=..."'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -r requirements-dev.txt
	touch $@

node_modules/.ok: package.json
	npm install --no-audit --no-fund
	touch $@

setup: $(VENV)/.ok node_modules/.ok

wheel: setup
	$(PY) -m maturin build --release -m rustlib/python/Cargo.toml -o $(BUILD)/wheels

extension: wheel
	$(PY) .ci/build_extension.py --wheels $(BUILD)/wheels --out $(BUILD)/extension

cli:
	cargo build --release -p limber-cli

demo: extension cli
	$(PY) .ci/with_extension.py --extension-dir $(BUILD)/extension -- demo --out out

test-rust:
	cargo test --workspace

test-python: extension cli
	$(PY) -m pytest -q tests

test: test-rust test-python

bench: extension cli
	$(PY) bench/run_all.py

clean:
	rm -rf $(BUILD) out target
