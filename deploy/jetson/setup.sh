#!/usr/bin/env bash
# Set up the robot's Jetson from this repository: the agent in a venv, udev rules, can0 through
# systemd-networkd, chrony, the zenoh-bridge-ros2dds config and the systemd units. Idempotent:
# a file already as it should be is left alone, so a second run changes nothing.
#
#   sudo deploy/jetson/setup.sh [--dry-run] [--root DIR] [--python PY] [--ch110-serial S] ...
#
# --dry-run prints every action and changes nothing; --root DIR installs under DIR (tests);
# --no-install skips apt and pip; --no-systemctl skips useradd, udevadm, modprobe and systemctl.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
dry_run=0
root=""
python="python3"
venv="/opt/rag3dsg/venv"
ch110_usb_id="10c4:ea60"
ch110_serial=""
do_install=1
do_systemctl=1
user="rag3dsg"
captures="/data/captures"
robot=""
router=""

usage() {
    sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
    cat <<EOF
options:
  --dry-run             print every action, change nothing
  --root DIR            prefix of every installed path (default: /)
  --python PY           the Python that makes the venv (default: python3; JetPack's is 3.10)
  --venv DIR            the venv (default: $venv)
  --ch110-usb-id V:P    the CH110's USB-serial ids (default: $ch110_usb_id, CP2104; CH340: 1a86:7523)
  --ch110-serial S      the adapter's USB serial (udevadm info -a -n /dev/ttyUSB0 | grep serial)
  --robot NAME          the robot's name (its certificate's); with --router, agent.yaml streams through the router
  --router HOST:PORT    the server's Zenoh router (TLS, the robot's certificate in /etc/rag3dsg/certs/)
  --no-install          skip apt-get and pip
  --no-systemctl        skip useradd, udevadm, modprobe and systemctl
EOF
}

# die, name_ok, run, put, put_once, make_dir
# shellcheck source=deploy/setup_lib.sh
source "$here/../setup_lib.sh"

while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry_run=1 ;;
        --root) [ $# -ge 2 ] || die "--root needs a directory"; root="${2%/}"; shift ;;
        --python) [ $# -ge 2 ] || die "--python needs an interpreter"; python="$2"; shift ;;
        --venv) [ $# -ge 2 ] || die "--venv needs a directory"; venv="$2"; shift ;;
        --ch110-usb-id) [ $# -ge 2 ] || die "--ch110-usb-id needs VENDOR:PRODUCT"; ch110_usb_id="$2"; shift ;;
        --ch110-serial) [ $# -ge 2 ] || die "--ch110-serial needs the serial"; ch110_serial="$2"; shift ;;
        --robot) [ $# -ge 2 ] || die "--robot needs a name"; robot="$2"; shift ;;
        --router) [ $# -ge 2 ] || die "--router needs HOST:PORT"; router="$2"; shift ;;
        --no-install) do_install=0 ;;
        --no-systemctl) do_systemctl=0 ;;
        -h|--help) usage; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done

[[ "$ch110_usb_id" =~ ^[0-9a-f]{4}:[0-9a-f]{4}$ ]] || die "--ch110-usb-id '$ch110_usb_id' is not VENDOR:PRODUCT in 4-digit lowercase hex"
[[ "$ch110_serial" =~ ^[A-Za-z0-9_.-]*$ ]] || die "--ch110-serial '$ch110_serial' has characters a USB serial does not"
[ -z "$root" ] || [ -d "$root" ] || [ "$dry_run" = 1 ] || die "--root '$root' is not a directory"
{ [ -z "$robot" ] && [ -z "$router" ]; } || { [ -n "$robot" ] && [ -n "$router" ]; } || die "give --robot and --router together"
[ -z "$robot" ] || name_ok "$robot" || die "--robot '$robot': lowercase letters, digits, '_', '-'"
[ -z "$router" ] || [[ "$router" =~ ^[A-Za-z0-9.-]+:[0-9]{1,5}$ ]] || die "--router '$router' is not HOST:PORT"

# 1. Packages and the agent.
if [ "$do_install" = 1 ]; then
    run apt-get install -y --no-install-recommends python3-venv chrony can-utils
    [ -x "$root$venv/bin/python" ] || run "$python" -m venv "$root$venv"
    run "$root$venv/bin/python" -m pip install --upgrade pip
    run "$root$venv/bin/python" -m pip install -c "$repo/constraints.txt" "${repo}[edge]"
else
    echo "- skipped: apt-get install, the venv at $root$venv and pip install '.[edge]' (--no-install)"
fi

# 2. The user the agent runs as, its config and its capture directory.
if [ "$do_systemctl" = 1 ]; then
    if id -u "$user" >/dev/null 2>&1; then echo "= user $user (exists)"; else
        run useradd --system --create-home --home-dir /var/lib/rag3dsg --groups dialout,plugdev,video "$user"
    fi
else
    echo "- skipped: useradd $user (--no-systemctl)"
fi
make_dir /etc/rag3dsg
make_dir /var/lib/rag3dsg
make_dir "$captures"
make_dir /etc/rag3dsg/certs
put_once /etc/rag3dsg/agent.yaml 0644 <"$here/agent.yaml"
if [ -n "$robot" ]; then
    # The robot's name and its stream through the router (TLS with /etc/rag3dsg/certs/); other lines kept.
    if [ "$dry_run" = 1 ] && [ ! -e "$root/etc/rag3dsg/agent.yaml" ]; then
        echo "+ python3 $here/configure_agent.py $root/etc/rag3dsg/agent.yaml --robot $robot --router $router"
    else
        run python3 "$here/configure_agent.py" "$root/etc/rag3dsg/agent.yaml" --robot "$robot" --router "$router"
    fi
fi
if [ -e "$root/etc/rag3dsg/stream.key" ]; then echo "= $root/etc/rag3dsg/stream.key (exists, kept)"; else
    # One key per robot; copy the same file to the server (deploy/README.md, "The stream key").
    # 32 random bytes as 64 hex digits, as `python -c "import secrets; print(secrets.token_hex(32))"`.
    printf '%s\n' "$(od -An -N32 -tx1 /dev/urandom | tr -d ' \n')" | put /etc/rag3dsg/stream.key 0600
fi
if [ "$do_systemctl" = 1 ]; then
    run chown -R "$user:$user" "$root/var/lib/rag3dsg" "$root$captures"
    run chown "root:$user" "$root/etc/rag3dsg/stream.key"
    run chmod 0640 "$root/etc/rag3dsg/stream.key"
fi

# 3. udev rules: /dev/ch110, the D435, the USB-CAN adapter as can0.
vendor="${ch110_usb_id%%:*}" product="${ch110_usb_id##*:}"
match="ATTRS{idVendor}==\"$vendor\", ATTRS{idProduct}==\"$product\""
[ -z "$ch110_serial" ] || match="$match, ATTRS{serial}==\"$ch110_serial\""
[ -n "$ch110_serial" ] || echo "! no --ch110-serial: /dev/ch110 is any $ch110_usb_id adapter (see ch110.md)"
sed -E "s/ATTRS\{idVendor\}==\"10c4\", ATTRS\{idProduct\}==\"ea60\"/$match/" "$here/99-ch110.rules" \
    | put /etc/udev/rules.d/99-ch110.rules 0644
put /etc/udev/rules.d/99-realsense-d435.rules 0644 <"$here/99-realsense-d435.rules"
put /etc/udev/rules.d/99-usb-can.rules 0644 <"$here/99-usb-can.rules"

# 4. can0 at 500 kbit/s (systemd-networkd), the gs_usb module at boot.
put /etc/modules-load.d/gs_usb.conf 0644 <"$here/gs_usb.conf"
put /etc/systemd/network/80-can0.network 0644 <"$here/80-can0.network"

# 5. chrony, the Zenoh bridge's config, the units.
put /etc/chrony/conf.d/rag3dsg.conf 0644 <"$here/chrony-rag3dsg.conf"
put /etc/rag3dsg/zenoh-bridge-ros2dds.json5 0644 <"$here/zenoh-bridge-ros2dds.json5"
put /etc/systemd/system/zenoh-bridge-ros2dds.service 0644 <"$here/zenoh-bridge-ros2dds.service"
sed "s#/opt/rag3dsg/venv#$venv#" "$here/edge-agent.service" | put /etc/systemd/system/edge-agent.service 0644

# 6. Make them live.
if [ "$do_systemctl" = 1 ]; then
    run udevadm control --reload-rules
    run udevadm trigger
    run modprobe gs_usb
    run systemctl daemon-reload
    run systemctl enable systemd-networkd chrony zenoh-bridge-ros2dds edge-agent
    run systemctl restart systemd-networkd chrony
else
    echo "- skipped: udevadm reload, modprobe gs_usb, systemctl daemon-reload/enable (--no-systemctl)"
fi
echo "done. Start with: sudo systemctl start zenoh-bridge-ros2dds edge-agent; follow: journalctl -u edge-agent -f"
