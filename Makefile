# Limber: the two commands are `make demo` and `make test` (see README.md).
# Needs: Rust (cargo), Python 3.11, Node.js 20 with npm (the glTF-Validator).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
BUILD  := build
OUT    := out

RUST_SOURCES  := Cargo.toml Cargo.lock $(shell find rustlib -name '*.rs' -o -name 'Cargo.toml' -o -name 'pyproject.toml' -o -name '*.pyi')
ADDON_SOURCES := $(shell find addon -type f -not -path '*/__pycache__/*' -not -name '*.pyc')
WHEEL_STAMP   := $(BUILD)/wheels/.built
EXT_STAMP     := $(BUILD)/extension/.built
FIXTURE       := tests/fixtures/CesiumMan.glb

.PHONY: setup wheel extension cli demo test test-rust test-python bench clean

$(VENV)/.ok: requirements-dev.txt
	@command -v $(PYTHON) >/dev/null || { echo "Limber needs Python 3.11 ($(PYTHON) not found); install it or set PYTHON=..."; exit 1; }
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Limber needs Python 3.11 (bpy 5.0 is built for it); set PYTHON=..."'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -r requirements-dev.txt
	touch $@

node_modules/.ok: package.json
	@command -v npm >/dev/null || { echo "the glTF-Validator needs Node.js 20 and npm (Debian: apt install nodejs npm)"; exit 1; }
	npm install --no-audit --no-fund
	touch $@

setup: $(VENV)/.ok node_modules/.ok

# The abi3 wheel of the binding (one per platform serves Blender 4.5 to 5.x).
# For a wheel that loads in Blender's own builds (glibc 2.28), use
# WHEEL_FLAGS="--zig --compatibility manylinux_2_28" (needs `pip install ziglang`).
WHEEL_FLAGS ?=
$(WHEEL_STAMP): $(VENV)/.ok $(RUST_SOURCES)
	$(PY) -m maturin build --release $(WHEEL_FLAGS) -m rustlib/python/Cargo.toml -o $(BUILD)/wheels
	touch $@

wheel: $(WHEEL_STAMP)

# The extension zip, built by Blender's own packager.
$(EXT_STAMP): $(WHEEL_STAMP) $(ADDON_SOURCES) .ci/build_extension.py
	$(PY) .ci/build_extension.py --wheels $(BUILD)/wheels --out $(BUILD)/extension
	touch $@

extension: $(EXT_STAMP)

cli:
	cargo build --release -p limber-cli
	cargo build --release -p limber-testkit --example sheet_synth

# Runs the main job through the installed extension in background Blender:
# rig from motion on CesiumMan's walk: out/demo.blend, out/demo.glb, out/demo.png.
demo: setup extension cli
	$(PY) .ci/with_extension.py --extension-dir $(BUILD)/extension -- demo --out $(OUT) --fixture $(FIXTURE)

test-rust:
	cargo test --workspace

# The suite installs the built zip into a scratch profile; test_demo checks
# the demo's outputs, so the demo runs first.
test-python: setup extension cli demo
	$(PY) -m pytest -q tests

test: test-rust test-python

bench: setup extension cli
	@for driver in bench/bench_*.py; do echo "== $$driver"; $(PY) $$driver || exit 1; done

clean:
	rm -rf $(BUILD) $(OUT) target
