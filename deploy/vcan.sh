#!/bin/sh
# Create a virtual CAN interface and bring it up, on a Linux machine whose kernel has SocketCAN.
#
#   sudo deploy/vcan.sh            # vcan0
#   sudo deploy/vcan.sh vcan1      # another name
#   sudo deploy/vcan.sh --remove vcan0
#
# Then `piezod emulate --link socketcan:vcan0` is a board on it and the daemon's
# `socketcan:vcan0` link reaches it; `candump vcan0` (can-utils) shows the traffic.
# For an interface that survives reboots, deploy/systemd/80-vcan0.netdev does the same
# through systemd-networkd. Kernels without CAN (containers, CI): deploy/uml-vcan/run.
set -eu

remove=no
if [ "${1:-}" = "--remove" ]; then
    remove=yes
    shift
fi
name=${1:-vcan0}
case "$name" in
    ''|*[!A-Za-z0-9_.-]*) echo "vcan.sh: not an interface name: '$name'" >&2; exit 2 ;;
esac
if [ "$(id -u)" -ne 0 ]; then
    echo "vcan.sh: needs root: sudo $0 $*" >&2
    exit 1
fi

if [ "$remove" = yes ]; then
    ip link delete dev "$name" type vcan
    echo "removed $name"
    exit 0
fi

if [ ! -d /sys/module/vcan ]; then
    if ! modprobe vcan 2>/dev/null; then
        echo "vcan.sh: cannot load the vcan module: this kernel has no SocketCAN (try deploy/uml-vcan/run)" >&2
        exit 1
    fi
fi
if [ ! -e "/sys/class/net/$name" ]; then
    ip link add dev "$name" type vcan
fi
ip link set dev "$name" up
ip -brief link show dev "$name"
