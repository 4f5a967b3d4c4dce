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

.PHONY: setup wheel extension cli demo pictures test test-rust test-python stubtest bench clean dist dist-setup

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

# The abi3 wheel of the binding for this machine (one per platform serves
# Blender 4.5 to 5.x). The wheels users get, for every platform, come from
# `make dist` below.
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

# The README's pictures of the Limber tab's panels, drawn from their layout
# (docs/panels/*.svg; tests/test_panel_pictures.py checks they are current).
pictures: setup extension
	$(PY) .ci/panel_pictures.py --extension-dir $(BUILD)/extension --out docs/panels

# Formatting and clippy (warnings are errors; the allowed lints and why are
# in Cargo.toml) before the tests.
test-rust:
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	cargo test --workspace

# The type stub against the built module (mypy's stubtest; seconds).
stubtest: $(WHEEL_STAMP)
	$(PY) .ci/stubtest.py --wheels $(BUILD)/wheels --work $(BUILD)/stubtest

# The suite installs the built zip into a scratch profile; test_demo checks
# the demo's outputs, so the demo runs first.
test-python: setup extension cli demo
	$(PY) -m pytest -q tests

test: test-rust stubtest test-python

# Every platform Blender runs on, cross-built here: build/dist/wheels (abi3
# wheels: Linux manylinux_2_28 via zig, Windows x64 via mingw-w64, macOS
# arm64 and x86_64 via zig) and build/dist/extension (one zip per platform
# from Blender's packager, each validated), then tests/test_dist.py on them.
# A full release build per platform: minutes each. `make test` builds only
# this machine's wheel.
DIST           := $(BUILD)/dist
DIST_PLATFORMS ?= linux-x64,windows-x64,macos-arm64,macos-x64
DIST_TARGETS   := x86_64-unknown-linux-gnu x86_64-pc-windows-gnu aarch64-apple-darwin x86_64-apple-darwin

$(VENV)/.dist-ok: $(VENV)/.ok requirements-dist.txt
	$(PY) -m pip install -r requirements-dist.txt
	touch $@

# The cross tools: Rust's standard library for each target (rustup), zig
# (the ziglang wheel, above) and Debian's mingw-w64 linker for Windows.
dist-setup: $(VENV)/.dist-ok
	rustup target add $(DIST_TARGETS)
	@command -v x86_64-w64-mingw32-gcc >/dev/null || { apt-get update -qq && apt-get install -y gcc-mingw-w64-x86-64; } || \
	  { echo "the Windows build needs Debian's gcc-mingw-w64-x86-64 (apt-get install gcc-mingw-w64-x86-64)"; exit 1; }

dist: dist-setup extension
	$(PY) .ci/build_dist.py --out $(DIST) --platforms $(DIST_PLATFORMS)
	LIMBER_DIST_DIR=$(DIST) LIMBER_REQUIRE_DIST=1 LIMBER_DIST_PLATFORMS=$(DIST_PLATFORMS) \
	  $(PY) -m pytest -q tests/test_dist.py

bench: setup extension cli
	@for driver in bench/bench_*.py; do echo "== $$driver"; $(PY) $$driver || exit 1; done

clean:
	rm -rf $(BUILD) $(OUT) target
