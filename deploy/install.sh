#!/bin/sh
# Install gammawatch on a Raspberry Pi OS 64-bit (Bookworm) companion or on the ground station:
#
#   sudo deploy/install.sh --role companion --drone d1     # a drone's Pi
#   sudo deploy/install.sh --role ground                   # the ground station (and its dashboard)
#
# It creates the user gammawatch, a venv under /opt/gammawatch with the project pip-installed
# (from this repository, or --from a wheel or another checkout), and installs the systemd units,
# the udev rules, the chrony snippet, the mavlink-router config (companion) and the config template
# of the role, then enables the units. Running it again changes nothing but what changed: the units,
# rules and snippet are replaced, the configs (edited per site) are kept, the venv is reused.
# It enables but never starts the units: a companion that starts may take off.
#
# --root DIR installs into DIR as if it were / (a chroot or an image being built): nothing outside
# DIR is touched, and nothing is asked of the running system (no daemon-reload, no udev reload).
# The venv is made with --python of the machine running this: for a root of another machine's
# Python (an image for the Pi), pass --no-python and run install.sh again inside it.
# --dry-run prints what it would do and does nothing.
set -eu

usage() {
    cat <<'EOF'
usage: install.sh --role companion|ground [--drone ID] [--from WHEEL|DIR] [--wheelhouse DIR]
                  [--root DIR] [--prefix DIR] [--python PYTHON] [--no-apt] [--no-python] [--dry-run]

  --role ROLE        companion (one drone's Pi) or ground (the ground station and its dashboard)
  --drone ID         the drone this companion flies (enables companion@ID); required for companion
  --from PATH        what pip installs: a wheel or a source tree (default: this repository)
  --wheelhouse DIR   install offline from the wheels in DIR (pip --no-index --find-links DIR)
  --root DIR         install into DIR instead of / (default /)
  --prefix DIR       where the venv lives, as seen from the root (default /opt/gammawatch)
  --python PYTHON    the interpreter of the venv (default: python3.11, else python3)
  --no-apt           do not apt-get install the system packages (python3-venv, chrony)
  --no-python        install only the system files; leave the venv as it is
  --dry-run          print the steps, change nothing
EOF
}

here=$(cd "$(dirname "$0")" && pwd)
role=""
drone=""
source="$(dirname "$here")"
wheelhouse=""
root="/"
prefix="/opt/gammawatch"
python=""
apt=yes
with_python=yes
dry_run=no

while [ $# -gt 0 ]; do
    case "$1" in
        --role) role=${2:?--role needs a value}; shift 2 ;;
        --drone) drone=${2:?--drone needs a value}; shift 2 ;;
        --from) source=${2:?--from needs a value}; shift 2 ;;
        --wheelhouse) wheelhouse=${2:?--wheelhouse needs a value}; shift 2 ;;
        --root) root=${2:?--root needs a value}; shift 2 ;;
        --prefix) prefix=${2:?--prefix needs a value}; shift 2 ;;
        --python) python=${2:?--python needs a value}; shift 2 ;;
        --no-apt) apt=no; shift ;;
        --no-python) with_python=no; shift ;;
        --dry-run) dry_run=yes; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown argument $1" >&2; usage >&2; exit 2 ;;
    esac
done

case "$role" in
    companion)
        # the same pattern as the config's ids: it names a unit instance and a key
        if ! printf '%s' "$drone" | grep -Eqx '[A-Za-z0-9_-]{1,64}'; then
            echo "install.sh: --role companion needs --drone ID ([A-Za-z0-9_-], as in the config's [[drones]])" >&2
            exit 2
        fi ;;
    ground) ;;
    *) echo "install.sh: --role must be companion or ground" >&2; usage >&2; exit 2 ;;
esac
case "$prefix" in /*) ;; *) echo "install.sh: --prefix must be absolute" >&2; exit 2 ;; esac

root=${root%/}
live=no  # installing onto the running system: then its services are told
[ -z "$root" ] && live=yes
user=gammawatch

say() { printf '+ %s\n' "$*"; }
run() {
    say "$@"
    [ "$dry_run" = yes ] || "$@"
}

# id of a group or user as ROOT's own files say (with --root the host's names do not apply)
lookup() {  # lookup passwd|group NAME
    [ -f "$root/etc/$1" ] && awk -F: -v n="$2" '$1 == n { print $3; exit }' "$root/etc/$1"
}

# file SRC DEST MODE [keep]: install SRC as ROOT/DEST; "keep" leaves an existing DEST alone
file() {
    dest="$root$3"
    if [ -f "$dest" ] && cmp -s "$here/$1" "$dest"; then
        return
    fi
    if [ "${4:-}" = keep ] && [ -e "$dest" ]; then
        say "keep $3 (edited here; the new template is $here/$1)"
        return
    fi
    run install -D -m "$2" "$here/$1" "$dest"
    changed=yes
}

changed=no

# unit NAME: install the unit, its venv and docs under --prefix
unit() {
    dest="$root/etc/systemd/system/$1"
    text=$(sed "s|/opt/gammawatch/|$prefix/|g" "$here/systemd/$1")
    if [ -f "$dest" ] && [ "$(cat "$dest")" = "$text" ]; then
        return
    fi
    say "install -D -m 0644 $here/systemd/$1 $dest (its paths under $prefix)"
    if [ "$dry_run" = no ]; then
        mkdir -p "$(dirname "$dest")"
        printf '%s\n' "$text" >"$dest"
        chmod 0644 "$dest"
    fi
    changed=yes
}

# 1. System packages: python3-venv for the venv, chrony for the field's clock (a Pi has no RTC).
installed() {  # the package is installed in ROOT
    dpkg-query --admindir="$root/var/lib/dpkg" -W -f='${Status}' "$1" 2>/dev/null | grep -q 'ok installed'
}
if [ "$apt" = yes ]; then
    missing=""
    for pkg in python3-venv chrony; do
        installed "$pkg" || missing="$missing $pkg"
    done
    if [ -n "$missing" ] && [ "$live" = yes ]; then
        # the package lists may be stale or absent (a fresh image): refresh them first
        run apt-get update
        # shellcheck disable=SC2086  # one word per package
        run apt-get install -y --no-install-recommends $missing
    elif [ -n "$missing" ]; then
        echo "install.sh: $root lacks$missing: install them inside it (chroot $root apt-get install$missing)" >&2
    fi
fi

# 2. The user: a system account, no login (the units add the groups dialout and video).
if [ -z "$(lookup passwd "$user")" ]; then
    if [ "$live" = yes ]; then
        run useradd --system --user-group --home-dir /var/lib/gammawatch --no-create-home --shell /usr/sbin/nologin "$user"
    elif [ -f "$root/etc/passwd" ]; then
        run useradd --prefix "$root" --system --user-group --home-dir /var/lib/gammawatch --no-create-home --shell /usr/sbin/nologin "$user"
    else
        echo "install.sh: $root/etc/passwd does not exist: user $user not created" >&2
    fi
fi
gid=$(lookup group "$user" || true)

# 3. The venv and the project.
if [ "$with_python" = yes ]; then
    if [ -z "$python" ]; then
        python=$(command -v python3.11 || command -v python3) || { echo "install.sh: no python3 found" >&2; exit 1; }
    fi
    venv="$root$prefix/venv"
    if [ ! -x "$venv/bin/python" ]; then
        run "$python" -m venv "$venv"
    fi
    if [ -n "$wheelhouse" ]; then
        run "$venv/bin/python" -m pip install --quiet --no-index --find-links "$wheelhouse" --upgrade "$source"
    else
        run "$venv/bin/python" -m pip install --quiet --upgrade "$source"
    fi
fi

# 4. The system files.
if [ "$role" = companion ]; then
    unit companion@.service
else
    unit gammawatch-ground.service
    unit gammawatch-dashboard.service
    unit gammawatch-ground-shard@.service  # installed, enabled only by hand: one instance per shard beyond 0
fi
# the units' Documentation=
file ../docs/deploy-pi.md 0644 "$prefix/share/deploy-pi.md"
file udev/90-gammawatch.rules 0644 /etc/udev/rules.d/90-gammawatch.rules
file "chrony/$role.conf" 0644 /etc/chrony/conf.d/gammawatch.conf keep
# Debian's chrony.conf reads conf.d near its top and sets its own `makestep 1 3` further down; the
# last makestep wins, so on a companion it is commented out for the snippet's to apply.
chrony_conf="$root/etc/chrony/chrony.conf"
if [ "$role" = companion ] && [ -f "$chrony_conf" ] && grep -q '^makestep ' "$chrony_conf"; then
    run sed -i 's|^makestep |# gammawatch: conf.d/gammawatch.conf steps the clock instead: makestep |' "$chrony_conf"
fi
if [ "$role" = companion ]; then
    file mavlink-router/main.conf 0644 /etc/mavlink-router/main.conf keep
    configs="companion"
else
    configs="ground dashboard"
fi
# the configs name the keys' paths: readable by the service's group only
if [ ! -d "$root/etc/gammawatch" ]; then
    run install -d -m 0750 "$root/etc/gammawatch"
elif [ "$(stat -c %a "$root/etc/gammawatch")" != 750 ]; then
    run chmod 0750 "$root/etc/gammawatch"
fi
owned=/etc/gammawatch
for config in $configs; do
    file "config/$config.toml" 0640 "/etc/gammawatch/$config.toml" keep
    owned="$owned /etc/gammawatch/$config.toml"
done
# the operators' token (dashboard.token_file): without it the dashboard refuses every command
if [ "$role" = ground ]; then
    token=/etc/gammawatch/dashboard.token
    if [ ! -e "$root$token" ]; then
        say "write a new token to $token"
        if [ "$dry_run" = no ]; then
            (umask 0037 && od -An -N32 -tx1 /dev/urandom | tr -d ' \n' >"$root$token")
        fi
    fi
    owned="$owned $token"
fi
if [ -n "$gid" ]; then
    for path in $owned; do
        if [ -e "$root$path" ] && [ "$(stat -c %g "$root$path")" != "$gid" ]; then
            run chown "0:$gid" "$root$path"
        fi
    done
fi

# The credentials `ground_station keys` wrote (root's, mode 0600): the service reads its key through
# its group. The CA's key signs new certificates and belongs offline, not on a field machine.
keys="$root/etc/gammawatch/keys"
if [ -d "$keys" ] && [ -n "$gid" ]; then
    for key in "$keys"/*.key "$keys"/*.pem "$keys"/*.toml; do
        [ -f "$key" ] || continue
        [ "$(basename "$key")" = ca.key ] && continue
        if [ "$(stat -c %g "$key")" != "$gid" ] || [ "$(stat -c %a "$key")" != 640 ]; then
            run chown "0:$gid" "$key"
            run chmod 0640 "$key"
        fi
    done
    if [ -f "$keys/ca.key" ]; then
        echo "install.sh: $keys/ca.key is the CA's private key: keep it offline, not on this machine" >&2
    fi
fi

# 5. Enable (never start) the role's units.
if [ "$role" = companion ]; then
    units="companion@$drone.service"
else
    units="gammawatch-ground.service gammawatch-dashboard.service"
fi
if [ "$live" = yes ] && [ -d /run/systemd/system ]; then
    [ "$changed" = yes ] && run systemctl daemon-reload
    [ "$changed" = yes ] && run udevadm control --reload
    # shellcheck disable=SC2086  # one word per unit
    run systemctl enable $units
    if [ "$role" = companion ] && ! systemctl cat mavlink-router.service >/dev/null 2>&1; then
        echo "install.sh: mavlink-router is not installed: build it (docs/deploy-pi.md), the companion needs it" >&2
    fi
else
    # No systemd running (a chroot, an image, a container): what systemctl enable does for
    # WantedBy=multi-user.target, by hand, so that it needs no systemctl.
    wants="$root/etc/systemd/system/multi-user.target.wants"
    for unit in $units; do
        target="/etc/systemd/system/$(printf '%s' "$unit" | sed 's/@[^.]*\./@./')"
        if [ "$(readlink "$wants/$unit" 2>/dev/null)" != "$target" ]; then
            [ -d "$wants" ] || run mkdir -p "$wants"
            run ln -sfn "$target" "$wants/$unit"
        fi
    done
fi
echo "installed the $role${drone:+ $drone}${root:+ into $root}; start with: systemctl start $units (or reboot)"
