#!/usr/bin/env bash
# Installs confseq (Howard, Ramdas, McAuliffe & Sekhon's confidence
# sequences, C++ with Python bindings) into a virtual environment, for
# tests/confseq.rs: the second implementation our sequences are held to.
# PyPI has it as source only; its pinned build tools (pybind11 2.6) do not
# build under Python 3.11, so the build runs without isolation against a
# current pybind11. Needs Boost's headers (Debian's libboost-dev).
#
#   scripts/install-confseq.sh [VENV]     (default /var/tmp/scara-mc-py)
# Prints the venv's python, for SCARA_MC_PYTHON.
set -euo pipefail
venv="${1:-/var/tmp/scara-mc-py}"
py="$venv/bin/python"
if [ -x "$py" ] && "$py" -c "import confseq.boundaries" 2>/dev/null; then
    echo "$py"
    exit 0
fi
if [ ! -d /usr/include/boost/math ]; then
    SUDO=""
    if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
    $SUDO apt-get update -qq >&2
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libboost-dev >&2
fi
python3 -m venv "$venv" >&2
"$py" -m pip install -q --disable-pip-version-check \
    "pybind11==3.1.0" "cmake==4.5.1" "scikit-build==1.0.1" setuptools wheel >&2
"$py" -m pip install -q --disable-pip-version-check --no-build-isolation "confseq==0.0.11" >&2
"$py" -c "import confseq.boundaries" >&2
echo "$py"
