#!/usr/bin/env bash
# Install piezod as a systemd service on a Debian/Ubuntu lab machine, from a clone of the repository.
# Safe to run again (to upgrade): a lab's configuration and API key are never overwritten.
# Checked by tests/test_install_script.py.
set -euo pipefail

usage() {
    cat <<'EOF'
usage: sudo deploy/install.sh [--dry-run] [--prefix DIR]
       sudo deploy/install.sh --uninstall [--purge] [--dry-run] [--prefix DIR]

Installs piezod from this repository as the systemd service piezod:
  user and group piezod (home /var/lib/piezod, no login shell), in group dialout (serial adapters)
  /opt/piezod/venv               a virtual environment with piezod installed by pip
  /etc/piezod/piezod.toml        the configuration, from deploy/piezod.toml, only if there is none
  /etc/piezod/api-key            a random API key, only if there is none
  /etc/systemd/system/piezod.service, then systemctl daemon-reload and enable --now piezod

options:
  --dry-run      print every action instead of doing it
  --prefix DIR   install into DIR as a staging root (DIR/opt/piezod, DIR/etc/piezod,
                 DIR/etc/systemd/system): no user is created and systemctl is not run
  --uninstall    stop and disable piezod, remove its unit and /opt/piezod; keep /etc/piezod
                 (configuration, API key) and /var/lib/piezod (the job database)
  --purge        with --uninstall: remove /etc/piezod and /var/lib/piezod too
  -h, --help     this help

environment:
  PYTHON=python3               the Python (>= 3.11) that creates the virtual environment
  PIEZOD_INSTALL_SKIP_PIP=1    skip only the pip install into the virtual environment
EOF
}

say() { printf 'install.sh: %s\n' "$*"; }
die() {
    printf 'install.sh: %s\n' "$*" >&2
    exit 1
}

dry_run=no
uninstall=no
purge=no
prefix=""
while [ $# -gt 0 ]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
            ;;
        --dry-run) dry_run=yes ;;
        --uninstall) uninstall=yes ;;
        --purge) purge=yes ;;
        --prefix)
            if [ $# -lt 2 ] || [ -z "$2" ]; then
                say "--prefix needs a directory" >&2
                exit 2
            fi
            prefix=$2
            shift
            ;;
        --prefix=*)
            prefix=${1#--prefix=}
            [ -n "$prefix" ] || { say "--prefix needs a directory" >&2; exit 2; }
            ;;
        *)
            say "unknown argument: $1 (see --help)" >&2
            exit 2
            ;;
    esac
    shift
done
if [ "$purge" = yes ] && [ "$uninstall" = no ]; then
    say "--purge only goes with --uninstall" >&2
    exit 2
fi
if [ -n "$prefix" ]; then
    prefix=$(realpath -m -- "$prefix")
    [ "$prefix" != / ] || die "--prefix / is the machine itself: leave --prefix out"
fi

repo=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
opt_dir=$prefix/opt/piezod
venv=$opt_dir/venv
etc_dir=$prefix/etc/piezod
unit_dir=$prefix/etc/systemd/system
state_dir=$prefix/var/lib/piezod
PYTHON=${PYTHON:-python3}

# Every change goes through run, so --dry-run can show it instead.
run() {
    local quoted
    printf -v quoted '%q ' "$@"
    if [ "$dry_run" = yes ]; then
        say "would run: ${quoted% }"
    else
        say "running: ${quoted% }"
        "$@"
    fi
}

# systemctl only where systemd is the running init (sd_booted(3)'s test), never into a staging root.
systemd_running() { [ -d /run/systemd/system ]; }
use_systemctl() {
    if [ -n "$prefix" ]; then
        say "--prefix: not running systemctl"
        return 1
    fi
    if systemd_running; then
        return 0
    fi
    if [ "$dry_run" = yes ]; then
        say "systemd is not running here: a real run would skip these systemctl steps"
        return 0
    fi
    say "systemd is not running (no /run/systemd/system): skipping systemctl; start piezod yourself"
    return 1
}

if [ -z "$prefix" ] && [ "$dry_run" = no ] && [ "$(id -u)" -ne 0 ]; then
    die "needs root: sudo $0 $*"
fi

install_user() {
    if [ -n "$prefix" ]; then
        say "--prefix: not creating the user piezod"
        return
    fi
    if getent group piezod >/dev/null; then
        say "group piezod exists"
    else
        run groupadd --system piezod
    fi
    if getent passwd piezod >/dev/null; then
        say "user piezod exists"
    else
        run useradd --system --gid piezod --home-dir /var/lib/piezod --no-create-home \
            --shell /usr/sbin/nologin --comment "piezod daemon" piezod
    fi
    if ! getent group dialout >/dev/null; then
        say "warning: there is no group dialout: serial adapters may not be accessible to piezod"
    elif id -nG piezod 2>/dev/null | tr ' ' '\n' | grep -qx dialout; then
        say "user piezod is in group dialout"
    else
        run usermod --append --groups dialout piezod
    fi
}

install_venv() {
    if [ -x "$venv/bin/python" ]; then
        say "virtual environment $venv exists"
    else
        "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null ||
            die "piezod needs Python 3.11 or newer as '$PYTHON' (set PYTHON=... to choose another)"
        # Debian and Ubuntu ship venv's pip bootstrap separately.
        "$PYTHON" -c 'import ensurepip, venv' 2>/dev/null ||
            die "'$PYTHON -m venv' is not available: install the python3-venv package (apt install python3-venv)"
        run install -d -m 0755 "$opt_dir"
        run "$PYTHON" -m venv "$venv"
    fi
    if [ "${PIEZOD_INSTALL_SKIP_PIP:-}" = 1 ]; then
        say "PIEZOD_INSTALL_SKIP_PIP=1: not installing piezod into $venv"
    else
        run "$venv/bin/pip" install --disable-pip-version-check --upgrade "$repo"
    fi
    # Documentation= in piezod.service points here.
    install_file 0644 "$repo/README.md" "$opt_dir/README.md"
}

# install_file MODE SOURCE TARGET: copies only when the target differs, so a second run changes nothing.
install_file() {
    local mode=$1 source=$2 target=$3
    if [ -e "$target" ] && cmp -s -- "$source" "$target"; then
        say "$target is up to date"
    else
        run install -D -m "$mode" -- "$source" "$target"
    fi
}

# Files in /etc/piezod are root:piezod 0640: the service reads them, other users do not.
owned_by_piezod() {
    if [ -z "$prefix" ]; then
        run chown root:piezod -- "$@"
    fi
}

install_config() {
    if [ -d "$etc_dir" ]; then
        say "$etc_dir exists"
    else
        run install -d -m 0755 "$etc_dir"
    fi
    if [ -e "$etc_dir/piezod.toml" ]; then
        say "keeping $etc_dir/piezod.toml: an existing configuration is never overwritten" \
            "(compare it with $repo/deploy/piezod.toml)"
    else
        run install -m 0640 -- "$repo/deploy/piezod.toml" "$etc_dir/piezod.toml"
        owned_by_piezod "$etc_dir/piezod.toml"
        if [ "$dry_run" = no ]; then
            say "installed $etc_dir/piezod.toml: edit it for this lab's robots, then systemctl restart piezod"
        fi
    fi
    local key=$etc_dir/api-key
    if [ -e "$key" ]; then
        say "keeping the API key $key"
        return
    fi
    if [ "$dry_run" = yes ]; then
        say "would create $key: a random key (secrets.token_urlsafe(32)), mode 0640 root:piezod"
        return
    fi
    # Written under umask 077 and moved into place, so the key is never readable by others, even briefly.
    local tmp
    tmp=$(umask 077 && mktemp -- "$etc_dir/.api-key.XXXXXX")
    (umask 077 && "$PYTHON" -c 'import secrets; print(secrets.token_urlsafe(32))' >"$tmp") || {
        rm -f -- "$tmp"
        die "cannot create the API key with $PYTHON"
    }
    chmod 0640 -- "$tmp"
    owned_by_piezod "$tmp"
    mv -- "$tmp" "$key"
    local owner=", root:piezod"
    [ -z "$prefix" ] || owner=""
    say "created the API key $key (mode 0640$owner); clients send it in the X-API-Key header"
}

install_unit() {
    install_file 0644 "$repo/deploy/piezod.service" "$unit_dir/piezod.service"
    use_systemctl || return 0
    local was_active=no
    if systemd_running && systemctl is-active --quiet piezod.service; then
        was_active=yes
    fi
    run systemctl daemon-reload
    run systemctl enable --now piezod.service
    if [ "$was_active" = yes ]; then
        # Not restarted here: a restart stops the jobs that are running.
        say "piezod was already running: systemctl restart piezod runs the new version (running jobs are stopped)"
    fi
}

remove_piezod() {
    if [ -e "$unit_dir/piezod.service" ]; then
        local systemctl=no
        if use_systemctl; then
            systemctl=yes
            run systemctl disable --now piezod.service
        fi
        run rm -f -- "$unit_dir/piezod.service"
        if [ "$systemctl" = yes ]; then
            run systemctl daemon-reload
        fi
    else
        say "no $unit_dir/piezod.service"
    fi
    if [ -e "$opt_dir" ]; then
        run rm -rf -- "$opt_dir"
    else
        say "no $opt_dir"
    fi
    if [ "$purge" = yes ]; then
        local dir
        for dir in "$etc_dir" "$state_dir"; do
            if [ -e "$dir" ]; then
                run rm -rf -- "$dir"
            else
                say "no $dir"
            fi
        done
        if [ -z "$prefix" ]; then
            say "kept the user piezod (userdel piezod removes it)"
        fi
    else
        say "kept $etc_dir (configuration, API key) and $state_dir (job database);" \
            "--uninstall --purge removes them too"
    fi
}

if [ "$uninstall" = yes ]; then
    remove_piezod
else
    install_user
    install_venv
    install_config
    install_unit
fi
if [ "$dry_run" = yes ]; then
    say "dry run: nothing was changed"
elif [ "$uninstall" = yes ]; then
    say "piezod uninstalled${prefix:+ from $prefix}"
else
    say "piezod installed${prefix:+ into $prefix}"
fi
