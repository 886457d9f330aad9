#!/bin/sh
# Tools for the C runtime's optional checks, on Debian/Ubuntu (idempotent, non-interactive).
#   gcc, make          host build and tests (required; CI images have them)
#   valgrind           instructions per lae_step (bench/c_runtime.py)
#   gcc-arm-none-eabi, libnewlib-arm-none-eabi   Cortex-M4F build (tests/test_c_runtime_arm.py)
#   qemu-system-arm    golden vectors on an emulated STM32F405 (netduinoplus2)
set -eu
PKGS="gcc make valgrind gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
missing=""
for p in $PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -z "$missing" ]; then
    echo "all present:$PKGS"
    exit 0
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# shellcheck disable=SC2086
$SUDO apt-get install -y -qq --no-install-recommends $missing
echo "installed:$missing"
