#!/bin/sh
# Installs the C-side dependencies when missing: gcc, make, cmake, SUNDIALS 6.4 from Debian, and
# for the firmware (issue 24) the Arm cross compiler, newlib and QEMU's Arm system emulator, and
# chromium (the documentation's screenshot test, tests/test_docs.py).
# As root it installs them; otherwise it prints the one line to run.
PACKAGES="gcc make cmake libsundials-dev gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm chromium"
if dpkg -s libsundials-dev >/dev/null 2>&1 && command -v gcc >/dev/null 2>&1 \
        && command -v cmake >/dev/null 2>&1 && command -v arm-none-eabi-gcc >/dev/null 2>&1 \
        && dpkg -s libnewlib-arm-none-eabi >/dev/null 2>&1 && command -v qemu-system-arm >/dev/null 2>&1 \
        && command -v chromium >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing $PACKAGES with apt-get ..."
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $PACKAGES >/dev/null
else
    echo "note: the C and firmware tests need these Debian packages; install them with: sudo apt-get install $PACKAGES"
fi
