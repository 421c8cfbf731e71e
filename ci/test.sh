#!/usr/bin/env bash
# The whole test suite, as CI runs it: system packages, formatting, lints, then every test.
set -euo pipefail
cd "$(dirname "$0")/.."
ci/install-deps.sh --tests
# Quiet Mesa's window-system noise on machines without a display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# The browser test fails here, instead of skipping, when Chromium is missing.
export PHYSSPLAT_REQUIRE_BROWSER=1
cargo fmt --all -- --check
cargo clippy --all-targets --locked -- -D warnings
cargo test --locked
