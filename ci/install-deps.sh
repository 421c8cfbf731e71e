#!/usr/bin/env bash
# Installs the Debian/Ubuntu packages physsplat and its tests need, when they are missing:
# ffmpeg (video encoding) and Mesa's lavapipe Vulkan driver with the loader (GPU tests on the CPU).
# With `--tests`, also a one-node Slurm (slurmctld, slurmd, the client commands, munge) for the
# test that runs exported batch scripts on a real cluster (tests/slurm.rs, ci/slurm/start.sh), and
# Chromium with chromedriver for the dashboard's browser test.
# Runs apt-get through sudo when not root. Safe to run again: it does nothing when all are present.
set -euo pipefail

packages=(ffmpeg mesa-vulkan-drivers libvulkan1 libegl1 libegl-mesa0 libgl1-mesa-dri)
if [ "${1:-}" = "--tests" ]; then
    # Headless Chromium and its WebDriver for the dashboard's browser test (tests/dashboard.rs).
    packages+=(slurmctld slurmd slurm-client munge chromium chromium-driver)
fi
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "physsplat needs: ${missing[*]}; install them with your system's package manager." >&2
        exit 1
    fi
    sudo=""
    if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
    echo "installing ${missing[*]} ..." >&2
    # Packages with daemons (munge, Slurm) must not start them system-wide while installing: the
    # tests start their own. policy-rc.d answering 101 tells maintainer scripts so.
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        printf '#!/bin/sh\nexit 101\n' | $sudo tee /usr/sbin/policy-rc.d >/dev/null
        $sudo chmod 755 /usr/sbin/policy-rc.d
        trap '$sudo rm -f /usr/sbin/policy-rc.d' EXIT
    fi
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# rustfmt and clippy are part of the test command.
if command -v rustup >/dev/null 2>&1; then
    for c in rustfmt clippy; do
        rustup component list --installed 2>/dev/null | grep -q "^$c" || rustup component add "$c" >/dev/null 2>&1 || true
    done
fi

# With `--tests`: the Open Job Description runner (PyPI `openjd-cli`) in a virtual environment
# under target/, for the test that runs an exported job template (tests/openjd.rs).
if [ "${1:-}" = "--tests" ]; then
    venv="$(cd "$(dirname "$0")/.." && pwd)/target/test-tools/openjd"
    if [ ! -x "$venv/bin/openjd" ]; then
        echo "installing openjd-cli into $venv ..." >&2
        rm -rf "$venv"
        if ! python3 -m venv "$venv" >/dev/null 2>&1; then
            # Debian's python3 makes virtual environments only with python3-venv.
            rm -rf "$venv"
            sudo=""
            if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
            DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends python3 python3-venv >/dev/null
            python3 -m venv "$venv"
        fi
        "$venv/bin/pip" install -q --disable-pip-version-check "openjd-cli==0.8.0"
    fi
fi
