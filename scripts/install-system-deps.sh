#!/bin/sh
# Installs the system dependencies when missing: gcc, make, cmake, SUNDIALS 6.4 (the C parts) and
# chromium (the documentation's screenshot test, tests/test_docs.py), all from Debian.
# As root it installs them; otherwise it prints the one line to run.
if dpkg -s libsundials-dev >/dev/null 2>&1 && command -v gcc >/dev/null 2>&1 \
        && command -v cmake >/dev/null 2>&1 && command -v chromium >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing gcc, make, cmake, libsundials-dev (SUNDIALS) and chromium with apt-get ..."
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc make cmake libsundials-dev chromium >/dev/null
else
    echo "note: the C tests need SUNDIALS and the docs' screenshot test chromium; install them with: sudo apt-get install gcc make cmake libsundials-dev chromium"
fi
